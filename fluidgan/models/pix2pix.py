# Pix2Pix (Isola et al. 2017): conditional GAN with an L1 term, G: A -> B, a PatchGAN critic that
# judges cat(A, B); optionally WGAN-GP (Gulrajani et al. 2017) with n_critic critic steps per G step,
# a temporal-change L1 term on consecutive frames of one camera path, and a fluid-only ray-trace output
# (fluid radiance + coverage composited over the forward-rendered background, issue 12 s.1).
"""Pix2PixModule: paired image-to-image translation, manual optimization (D step, then G step)."""
from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from fluidgan.models import fluid
from fluidgan.models.common import DEFAULT_LOSS_BOUND, GANModule, check_init_args, maybe_compile
from fluidgan.models.losses import gradient_penalty, temporal_change_loss
from fluidgan.validate import number


class Pix2PixModule(GANModule):
    """Pix2Pix with the objective of Isola et al. (2017), Eq. 4:
    G* = arg min_G max_D L_cGAN(G, D) + lambda_l1 * E|B - G(A)|_1, lambda_l1 = 100.

    Parameters
    ----------
    generator, discriminator: partial constructors (Hydra ``_partial_: true``) called as
        ``generator(input_nc=in_channels, output_nc=out_channels)`` and
        ``discriminator(input_nc=in_channels + out_channels)`` (the critic sees cat(A, B); under
        fluid_only ``in_channels + 3``, cat(A, composite)).
    in_channels, out_channels: image channels of A and B (3 for both encodings).
    gan_mode: "vanilla" | "lsgan" | "hinge" | "wgan-gp"; under wgan-gp the critic gets a gradient
        penalty (weight `gp_lambda`) and steps on every batch, the generator every `n_critic`-th.
    lr, betas: Adam settings of both networks (pix2pix: 2e-4, (0.5, 0.999)).
    lambda_l1: weight of the L1 term.
    lambda_temporal: weight of the temporal term lambda_temporal * mean |(G(A_t+1) - G(A_t)) -
        (B_t+1 - B_t)| (`fluidgan.models.losses.temporal_change_loss`) on batches of consecutive
        frames of one camera path (``data.temporal_pairs=true``: A_next, B_next). 0 (default): off,
        no second generator input, the step is that of plain Pix2Pix. When > 0, G runs once on
        cat(A, A_next) (batch norm sees both frames, as one frame's statistics at test time); the
        GAN and L1 terms and the critic use frame t only.
    lambda_l1_next: weight of a plain L1 term on the next frame, lambda_l1_next * mean |G(A_t+1) -
        B_t+1| (the same temporal batches). The control of the temporal term: with lambda_temporal=0
        and lambda_l1_next=lambda_l1 the generator gets the same two frames per batch, but no loss
        on their change, so a gain of lambda_temporal over it is not merely one of seeing more
        frames. 0 (default): off.
    n_epochs, n_epochs_decay: constant learning rate for n_epochs, then linear decay over
        n_epochs_decay epochs (train for n_epochs + n_epochs_decay epochs).
    gradient_clip_val: max global gradient norm per optimizer (unscaled under 16-mixed), or None.
    channels_last: convert weights and image batches to channels_last memory format.
    compile_generator: run the generator through ``torch.compile``. The critic is never compiled
        under wgan-gp (its penalty needs a double backward); ``compile_discriminator`` compiles it
        otherwise.
    fused_adam: Adam as one fused kernel per optimizer step when all parameters are on CUDA
        (``torch.optim.Adam(fused=True)``), the multi-tensor ``foreach`` path otherwise; False
        leaves PyTorch's default (foreach on CUDA). Same update rule either way.
    finite_check_every: how often (training steps) the NaN/inf guard reads its device-side record
        on the host and raises `NonFiniteLoss` (naming term, first bad step, and the window). 1
        checks every term before each optimizer step (one host sync per term group); None
        (default) means 1 on CPU and the trainer's ``log_every_n_steps`` elsewhere (on CUDA a
        per-step read stalls the launch queue; the logger reads on those steps anyway). Deferred
        checks also run at the end of every epoch, of training, and before a checkpoint is saved.
    loss_bound: a loss term whose magnitude exceeds this stops training with `LossExploded`
        (default 1e6; healthy terms stay below ~1e3, an exploding run passes 1e6 within a few
        steps); None disables the bound (NaN/inf still stop the run).
    val_flip: also compute FLIP in validation (slower than PSNR/SSIM).
    val_examples: how many images of the first validation batch to keep for the image grid.
    target: "normals" | "raytrace" (what B holds; the image-grid callback shades normals targets).
    fluid_only: the generator predicts the fluid only (`fluidgan.models.fluid`): out_channels 4
    (fluid display sRGB + coverage alpha), composited over the background channels of A
    (data.background_input=true, in_channels 6; 7 with the mesh mask of data.input.meshes, the
    background then the scene without fluid, data.background_meshes) as G(A) = alpha * fluid + (1 - alpha) * background;
    `translate` returns the composite, so validation, image grids, compare and the real-time
    renderer see the final image. The L1 term becomes the mean over the target's fluid pixels
    (batch "mask") of |fluid - B| (no gradient into the fluid channels outside the mask), plus
    lambda_coverage * BCE(alpha, mask). The critic judges cat(A, composite) against cat(A, B) (B
    is itself the fluid over that background), so it also sees wrong coverage.
    lambda_coverage: weight of the coverage BCE (fluid_only only).

    Batches are dicts with "A" and "B": float (N, C, H, W) in [-1, 1] (and "A_next", "B_next" of the
    same shape for the temporal term). Logged: train/loss_D, train/loss_D_gp (wgan-gp), train/loss_G_gan,
    train/loss_G_l1, train/loss_G_temporal (lambda_temporal > 0), train/loss_G_l1_next (lambda_l1_next > 0),
    train/loss_G_coverage (fluid_only), val/l1, val/psnr, val/ssim, val/flip.
    """

    def __init__(self, generator: Callable[..., nn.Module], discriminator: Callable[..., nn.Module],
                 in_channels: int = 3, out_channels: int = 3, gan_mode: str = "vanilla",
                 lr: float = 2e-4, betas: Sequence[float] = (0.5, 0.999), n_critic: int | None = None,
                 gp_lambda: float | None = None, lambda_l1: float = 100.0, lambda_temporal: float = 0.0,
                 lambda_l1_next: float = 0.0, n_epochs: int = 100,
                 n_epochs_decay: int = 100, gradient_clip_val: float | None = None,
                 channels_last: bool = False, compile_generator: bool = False,
                 compile_discriminator: bool = False, val_flip: bool = True,
                 val_examples: int = 4, target: str = "normals", fused_adam: bool = True,
                 finite_check_every: int | None = None,
                 loss_bound: float | None = DEFAULT_LOSS_BOUND, fluid_only: bool = False,
                 lambda_coverage: float = 10.0, critic_warmup_steps: int = 0):
        check_init_args(Pix2PixModule.__init__, {k: v for k, v in locals().items() if k != "self"})
        super().__init__()
        self.save_hyperparameters(ignore=["generator", "discriminator"])
        self.hparams["betas"] = [float(b) for b in betas]
        self._setup_common(gan_mode=gan_mode, lr=lr, betas=betas, n_critic=n_critic,
                           gp_lambda=gp_lambda, n_epochs=n_epochs, n_epochs_decay=n_epochs_decay,
                           gradient_clip_val=gradient_clip_val, channels_last=channels_last,
                           val_flip=val_flip, val_examples=val_examples, fused_adam=fused_adam,
                           finite_check_every=finite_check_every, loss_bound=loss_bound,
                           critic_warmup_steps=critic_warmup_steps)
        for name, weight in (("lambda_l1", lambda_l1), ("lambda_temporal", lambda_temporal),
                             ("lambda_l1_next", lambda_l1_next), ("lambda_coverage", lambda_coverage)):
            number(weight, f"model.{name}")  # NaN / inf weights would train on garbage silently
        if lambda_l1 < 0 or lambda_temporal < 0 or lambda_l1_next < 0:
            raise ValueError(f"lambda_l1, lambda_temporal and lambda_l1_next must be >= 0, got {lambda_l1}, "
                             f"{lambda_temporal}, {lambda_l1_next}")
        self._check_fluid_only(fluid_only, in_channels, out_channels, target, lambda_coverage)
        self.generator = generator(input_nc=in_channels, output_nc=out_channels)
        # the critic judges images: fluid_only's 4 output channels become a 3-channel composite
        image_channels = fluid.FLUID_CHANNELS if fluid_only else out_channels
        self.discriminator = discriminator(input_nc=in_channels + image_channels)
        self._check_critics([self.discriminator], compile_discriminator)
        if channels_last:
            self.to(memory_format=torch.channels_last)
        # Compiled callables are kept outside the module tree: checkpoint keys stay the plain ones.
        self.__dict__["_G"] = maybe_compile(self.generator, compile_generator)
        self.__dict__["_D"] = maybe_compile(self.discriminator, compile_discriminator)

    @staticmethod
    def _check_fluid_only(fluid_only: bool, in_channels: int, out_channels: int, target: str,
                          lambda_coverage: float) -> None:
        if lambda_coverage < 0:
            raise ValueError(f"lambda_coverage must be >= 0, got {lambda_coverage}")
        if not fluid_only:
            return
        # in: the impostor (3), with data.input.meshes the mesh mask (1), the background (3, last)
        need = {"model.out_channels": (out_channels, (fluid.OUTPUT_CHANNELS,)),
                "model.in_channels": (in_channels, (3 + fluid.BACKGROUND_CHANNELS, 4 + fluid.BACKGROUND_CHANNELS)),
                "model.target": (target, ("raytrace",))}
        bad = {k: got for k, (got, want) in need.items() if got not in want}
        if bad:
            raise ValueError(f"model.fluid_only=true predicts fluid radiance + coverage of a ray-traced "
                             f"target over the background channels of the input: it needs "
                             f"{ {k: ' or '.join(map(str, want)) for k, (_, want) in need.items()} } (and "
                             f"data.background_input=true; in_channels 7 with data.input.meshes), got {bad}")

    def generator_parameters(self):
        return list(self.generator.parameters())

    def critic_parameters(self):
        return list(self.discriminator.parameters())

    def translate(self, A: torch.Tensor) -> torch.Tensor:
        """G(A) (B,3,H,W) in [-1,1]; fluid_only: the composite over A's background channels."""
        return self._generate(A)[0]

    def _generate(self, A: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(final image (B,3,H,W), raw generator output (B,out_channels,H,W)), both in [-1,1]."""
        raw = self._G(A)
        if not self.hparams.fluid_only:
            return raw, raw
        return fluid.composite_output(raw, fluid.background_from_input(A)), raw

    def reconstruction_terms(self, raw: torch.Tensor, fake_B: torch.Tensor, B: torch.Tensor,
                             batch) -> dict[str, torch.Tensor]:
        """The weighted L1 term (whole frame; fluid_only: over the target's fluid pixels) and, for
        fluid_only, the coverage BCE against the batch's target coverage "mask" (B,1,H,W)."""
        hp = self.hparams
        if not hp.fluid_only:
            return {"loss_G_l1": hp.lambda_l1 * F.l1_loss(fake_B.float(), B.float())}
        if "mask" not in batch:
            raise KeyError(f"model.fluid_only=true needs the target coverage 'mask' in each batch, got "
                           f"keys {sorted(batch)}")
        mask = batch["mask"].to(raw.device)
        fluid_rgb, alpha = fluid.split_output(raw)
        return {"loss_G_l1": hp.lambda_l1 * fluid.masked_l1(fluid_rgb, B, mask),
                "loss_G_coverage": hp.lambda_coverage * fluid.coverage_bce(alpha, mask)}

    @staticmethod
    def next_images(batch) -> tuple[torch.Tensor, torch.Tensor]:
        """(A_next, B_next) of a temporal batch, each the shape of A / B."""
        if "A_next" not in batch or "B_next" not in batch:
            raise KeyError(f"model.lambda_temporal > 0 (or lambda_l1_next > 0) needs batches of consecutive frames "
                           f"(A_next, B_next): set data.temporal_pairs=true and data.camera_path=true; "
                           f"got keys {sorted(batch)}")
        return batch["A_next"], batch["B_next"]

    def training_step(self, batch, batch_idx: int) -> None:
        opt_g, opt_d = self.optimizers()
        A, B = self.images(batch)  # (N, C_in, H, W), (N, 3, H, W) (fluid_only: G gives 4, composited to 3)
        hp = self.hparams
        temporal = hp.lambda_temporal > 0 or hp.lambda_l1_next > 0
        if temporal:
            A_next, B_next = self.next_images(batch)
        self.guard_inputs(batch, batch_idx, ("A", "B", "A_next", "B_next") if temporal else ("A", "B"))

        with self.toggled(opt_g):  # G forward with G trainable, D frozen
            if temporal:  # one pass over both frames: (2N, C_out, H, W) -> two (N, C_out, H, W)
                both, raw = self._generate(torch.cat([A, A_next]))
                (fake_B, fake_B_next), raw = both.chunk(2), raw.chunk(2)[0]
            else:
                fake_B, raw = self._generate(A)

        # Critic step: real pair cat(A, B) against fake pair cat(A, G(A)).
        with self.toggled(opt_d):
            fake_d = fake_B.detach()
            real_pred = self._D(torch.cat([A, B], 1)).float()
            fake_pred = self._D(torch.cat([A, fake_d], 1)).float()
            terms = {"loss_D": self.gan.discriminator_loss(real_pred, fake_pred)}
            if self.use_gp:
                terms["loss_D_gp"] = gradient_penalty(self.discriminator, B, fake_d, condition=A,
                                                      lambda_gp=self.gan.gp_lambda)
            self.guard(terms, batch_idx)
            self.step_optimizer(opt_d, sum(terms.values()))
        log = {f"train/{k}": v.detach() for k, v in terms.items()}

        if self.generator_turn():
            with self.toggled(opt_g):
                g_terms = {"loss_G_gan": self.gan.generator_loss(self._D(torch.cat([A, fake_B], 1)).float()),
                           **self.reconstruction_terms(raw, fake_B, B, batch)}
                if hp.lambda_temporal > 0:
                    g_terms["loss_G_temporal"] = hp.lambda_temporal * temporal_change_loss(
                        fake_B, fake_B_next, B, B_next)
                if hp.lambda_l1_next > 0:
                    g_terms["loss_G_l1_next"] = hp.lambda_l1_next * F.l1_loss(fake_B_next.float(), B_next.float())
                self.guard(g_terms, batch_idx)
                self.step_optimizer(opt_g, sum(g_terms.values()))
            log.update({f"train/{k}": v.detach() for k, v in g_terms.items()})
        self.iteration += 1
        self.log_dict(log, prog_bar=False, on_step=True, on_epoch=True, batch_size=A.shape[0])
