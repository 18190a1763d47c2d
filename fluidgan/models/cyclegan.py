# CycleGAN (Zhu et al. 2017): G_A: A -> B, G_B: B -> A, critics D_A (on B) and D_B (on A), cycle and
# identity L1 terms, image pools of 50 fakes; optionally WGAN-GP critics with n_critic steps per G step.
"""CycleGANModule: unpaired (or paired) translation, manual optimization (G step, then D step)."""
from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from fluidgan.models.common import DEFAULT_LOSS_BOUND, GANModule, check_init_args, maybe_compile
from fluidgan.models.image_pool import ImagePool
from fluidgan.models.losses import gradient_penalty


class CycleGANModule(GANModule):
    """CycleGAN with the full objective of Zhu et al. (2017), Eq. 3, plus the identity term (Sec. 5.2):
    L = L_GAN(G_A, D_A) + L_GAN(G_B, D_B) + lambda_A |G_B(G_A(A)) - A|_1 + lambda_B |G_A(G_B(B)) - B|_1
        + lambda_identity (lambda_B |G_A(B) - B|_1 + lambda_A |G_B(A) - A|_1).

    Parameters
    ----------
    generator: partial constructor called twice, ``generator(input_nc=in, output_nc=out)`` for G_A
        and ``generator(input_nc=out, output_nc=in)`` for G_B.
    discriminator: partial constructor called as ``discriminator(input_nc=out_channels)`` for D_A
        (judges B images) and ``discriminator(input_nc=in_channels)`` for D_B (judges A images).
    lambda_A, lambda_B: cycle weights (10); lambda_identity: identity weight relative to them (0.5;
        needs in_channels == out_channels, else set 0).
    pool_size: image-pool size per critic (50; 0 disables).
    The remaining parameters are those of `Pix2PixModule` (default gan_mode "lsgan", CycleGAN's).

    Batches are dicts with "A" and "B": float (N, C, H, W) in [-1, 1]; they need not be paired.
    Logged: train/loss_G_A, loss_G_B, loss_G_cycle_A, loss_G_cycle_B, loss_G_idt_A, loss_G_idt_B,
    loss_D_A, loss_D_B (+ loss_D_A_gp, loss_D_B_gp); validation compares G_A(A) with B.
    """

    def __init__(self, generator: Callable[..., nn.Module], discriminator: Callable[..., nn.Module],
                 in_channels: int = 3, out_channels: int = 3, gan_mode: str = "lsgan",
                 lr: float = 2e-4, betas: Sequence[float] = (0.5, 0.999), n_critic: int | None = None,
                 gp_lambda: float | None = None, lambda_A: float = 10.0, lambda_B: float = 10.0,
                 lambda_identity: float = 0.5, pool_size: int = 50, n_epochs: int = 100,
                 n_epochs_decay: int = 100, gradient_clip_val: float | None = None,
                 channels_last: bool = False, compile_generator: bool = False,
                 compile_discriminator: bool = False, val_flip: bool = True,
                 val_examples: int = 4, target: str = "normals", seed: int = 0,
                 fused_adam: bool = True, finite_check_every: int | None = None,
                 loss_bound: float | None = DEFAULT_LOSS_BOUND, critic_warmup_steps: int = 0):
        check_init_args(CycleGANModule.__init__, {k: v for k, v in locals().items() if k != "self"})
        super().__init__()
        self.save_hyperparameters(ignore=["generator", "discriminator"])
        self.hparams["betas"] = [float(b) for b in betas]
        self._setup_common(gan_mode=gan_mode, lr=lr, betas=betas, n_critic=n_critic,
                           gp_lambda=gp_lambda, n_epochs=n_epochs, n_epochs_decay=n_epochs_decay,
                           gradient_clip_val=gradient_clip_val, channels_last=channels_last,
                           val_flip=val_flip, val_examples=val_examples, fused_adam=fused_adam,
                           finite_check_every=finite_check_every, loss_bound=loss_bound,
                           critic_warmup_steps=critic_warmup_steps)
        if min(lambda_A, lambda_B, lambda_identity) < 0:
            raise ValueError(f"lambdas must be >= 0, got A={lambda_A}, B={lambda_B}, identity={lambda_identity}")
        if lambda_identity > 0 and in_channels != out_channels:
            raise ValueError(f"the identity term needs in_channels == out_channels, got {in_channels} "
                             f"and {out_channels}; set lambda_identity: 0")
        self.G_A = generator(input_nc=in_channels, output_nc=out_channels)
        self.G_B = generator(input_nc=out_channels, output_nc=in_channels)
        self.D_A = discriminator(input_nc=out_channels)
        self.D_B = discriminator(input_nc=in_channels)
        self._check_critics([self.D_A, self.D_B], compile_discriminator)
        if channels_last:
            self.to(memory_format=torch.channels_last)
        self.fake_A_pool = ImagePool(pool_size, seed=seed)
        self.fake_B_pool = ImagePool(pool_size, seed=seed + 1)
        for name in ("G_A", "G_B"):  # compiled callables outside the module tree
            self.__dict__[f"_{name}"] = maybe_compile(getattr(self, name), compile_generator)
        for name in ("D_A", "D_B"):
            self.__dict__[f"_{name}"] = maybe_compile(getattr(self, name), compile_discriminator)

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        super().on_save_checkpoint(checkpoint)
        checkpoint["fluidgan_image_pools"] = {"A": self.fake_A_pool.state_dict(),
                                              "B": self.fake_B_pool.state_dict()}

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        super().on_load_checkpoint(checkpoint)
        pools = checkpoint.get("fluidgan_image_pools")
        if pools is not None:  # checkpoints written before the pools were saved refill them
            self.fake_A_pool.load_state_dict(pools["A"])
            self.fake_B_pool.load_state_dict(pools["B"])

    def generator_parameters(self):
        return list(self.G_A.parameters()) + list(self.G_B.parameters())

    def critic_parameters(self):
        return list(self.D_A.parameters()) + list(self.D_B.parameters())

    def translate(self, A: torch.Tensor) -> torch.Tensor:
        return self._G_A(A)

    def training_step(self, batch, batch_idx: int) -> None:
        opt_g, opt_d = self.optimizers()
        A, B = self.images(batch)  # (N, C_in, H, W), (N, C_out, H, W)
        self.guard_inputs(batch, batch_idx)
        hp = self.hparams
        log = {}

        with self.toggled(opt_g):  # both generators trainable, both critics frozen
            fake_B, fake_A = self._G_A(A), self._G_B(B)
            if self.generator_turn():
                l1 = lambda x, y: F.l1_loss(x.float(), y.float())  # noqa: E731
                terms = {"loss_G_A": self.gan.generator_loss(self._D_A(fake_B).float()),
                         "loss_G_B": self.gan.generator_loss(self._D_B(fake_A).float()),
                         "loss_G_cycle_A": hp.lambda_A * l1(self._G_B(fake_B), A),
                         "loss_G_cycle_B": hp.lambda_B * l1(self._G_A(fake_A), B)}
                if hp.lambda_identity > 0:
                    terms["loss_G_idt_A"] = hp.lambda_identity * hp.lambda_B * l1(self._G_A(B), B)
                    terms["loss_G_idt_B"] = hp.lambda_identity * hp.lambda_A * l1(self._G_B(A), A)
                self.guard(terms, batch_idx)
                self.step_optimizer(opt_g, sum(terms.values()))
                log.update(terms)

        with self.toggled(opt_d):  # critics on real images against pooled fakes
            pooled_B = self.fake_B_pool.query(fake_B.detach())
            pooled_A = self.fake_A_pool.query(fake_A.detach())
            terms = {"loss_D_A": self.gan.discriminator_loss(self._D_A(B).float(), self._D_A(pooled_B).float()),
                     "loss_D_B": self.gan.discriminator_loss(self._D_B(A).float(), self._D_B(pooled_A).float())}
            if self.use_gp:
                terms["loss_D_A_gp"] = gradient_penalty(self.D_A, B, pooled_B, lambda_gp=self.gan.gp_lambda)
                terms["loss_D_B_gp"] = gradient_penalty(self.D_B, A, pooled_A, lambda_gp=self.gan.gp_lambda)
            self.guard(terms, batch_idx)
            self.step_optimizer(opt_d, sum(terms.values()))
            log.update(terms)
        self.iteration += 1
        self.log_dict({f"train/{k}": v.detach() for k, v in log.items()}, on_step=True, on_epoch=True,
                      batch_size=A.shape[0])
