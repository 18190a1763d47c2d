# GAN objectives (vanilla BCE, least squares, hinge, Wasserstein) and the WGAN-GP gradient penalty,
# computed in fp32 on the mean-over-patches score, the same at every resolution and precision; the
# temporal-change L1 term of consecutive frames.
"""GAN losses for patch discriminators.

A discriminator (critic) returns a score map (B, 1, h, w) (one logit per patch) or (B,) / (B, 1);
every loss averages over patches and batch. Formulas (D = discriminator score, r = real, f = fake):

=========  ======================================================  ============================
mode       discriminator loss                                      generator loss
=========  ======================================================  ============================
vanilla    mean softplus(-D(r)) + mean softplus(D(f))  (BCE)       mean softplus(-D(f))  (NS)
lsgan      mean (D(r) - 1)^2 + mean D(f)^2                         mean (D(f) - 1)^2
hinge      mean relu(1 - D(r)) + mean relu(1 + D(f))               -mean D(f)
wgan-gp    mean D(f) - mean D(r)  (+ `gradient_penalty`)           -mean D(f)
=========  ======================================================  ============================

The discriminator loss is the plain sum of its real and fake terms; pix2pix halves it, which Adam
does not see (it is invariant to a constant loss scale up to its eps).

Gradient penalty (Gulrajani et al. 2017, Eq. 3), resolution-independent form: the critic's scalar
score per sample is the mean over its P patches, s(x) = (1/P) sum_p D_p(x), the same reduction as
the loss. The raw gradient norm ||grad s|| shrinks like 1/sqrt(P) as the image grows (a 1x1-conv
critic D_p = w.x_p gives ||grad s|| = ||w|| / sqrt(P)), so a fixed target 1 would mean a different
constraint at every resolution. We penalise

    g(x) = sqrt(P) * ||grad_x s(x)||_2 = ||grad_x sum_p D_p(x)||_2 / sqrt(P),

the root-mean-square over patches of the per-patch gradient norm when patches do not overlap
(exactly ||w|| for a 1x1-conv or per-pixel linear critic at any size, and the paper's ||grad D||
when P = 1), penalty = lambda * mean_batch (g - 1)^2.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

MODES = ("vanilla", "lsgan", "hinge", "wgan-gp")


class GANLoss:
    """Adversarial loss of one `mode` (see the module table) with its optimizer defaults.

    Args:
        mode: "vanilla" | "lsgan" | "hinge" | "wgan-gp".
        n_critic: discriminator steps per generator step; default 5 for wgan-gp (Gulrajani et al.
            2017, Algorithm 1), 1 otherwise.
        gp_lambda: weight of `gradient_penalty`; default 10 for wgan-gp (must be > 0 there: an
            unconstrained Wasserstein critic diverges), 0 otherwise (> 0 adds the same penalty).

    Scores are tensors of any shape whose first dimension is the batch, any float dtype and device;
    the losses are fp32 scalars on that device.
    """

    def __init__(self, mode: str = "vanilla", n_critic: int | None = None,
                 gp_lambda: float | None = None):
        if mode not in MODES:
            raise ValueError(f"GAN loss mode must be one of {MODES}, got {mode!r}")
        self.mode = mode
        wgan = mode == "wgan-gp"
        if n_critic is None:
            n_critic = 5 if wgan else 1
        if isinstance(n_critic, bool) or int(n_critic) != n_critic or n_critic < 1:
            raise ValueError(f"n_critic must be an integer >= 1, got {n_critic!r}")
        self.n_critic = int(n_critic)
        self.gp_lambda = float(gp_lambda) if gp_lambda is not None else (10.0 if wgan else 0.0)
        if not math.isfinite(self.gp_lambda) or self.gp_lambda < 0:
            raise ValueError(f"gp_lambda must be finite and >= 0, got {gp_lambda!r}")
        if wgan and self.gp_lambda == 0:
            raise ValueError("wgan-gp needs gp_lambda > 0 (the paper uses 10); a Wasserstein "
                             "critic without the gradient penalty is unconstrained and diverges")

    @property
    def default_betas(self) -> tuple[float, float]:
        """Adam (beta1, beta2): (0.0, 0.9) for wgan-gp (Gulrajani et al. 2017, Algorithm 1),
        (0.5, 0.999) for the others (Radford et al. 2016; pix2pix, CycleGAN)."""
        return (0.0, 0.9) if self.mode == "wgan-gp" else (0.5, 0.999)

    @property
    def uses_gradient_penalty(self) -> bool:
        """Whether the training step must add `gradient_penalty(..., lambda_gp=self.gp_lambda)`."""
        return self.gp_lambda > 0

    def generator_loss(self, fake_pred: torch.Tensor) -> torch.Tensor:
        """Generator's adversarial loss on the discriminator's scores of generated images."""
        f = _scores(fake_pred, "fake_pred")
        if self.mode == "vanilla":  # non-saturating: BCE(D(f), 1) = -log sigmoid(D(f))
            return F.softplus(-f).mean()
        if self.mode == "lsgan":
            return (f - 1.0).square().mean()
        return -f.mean()  # hinge and wgan-gp

    def discriminator_loss(self, real_pred: torch.Tensor, fake_pred: torch.Tensor) -> torch.Tensor:
        """Discriminator's (critic's) loss on scores of real and (detached) generated images; the
        wgan-gp penalty is not included (it needs the critic: see `gradient_penalty`)."""
        r, f = _scores(real_pred, "real_pred"), _scores(fake_pred, "fake_pred")
        if self.mode == "vanilla":  # BCE(D(r), 1) + BCE(D(f), 0)
            return F.softplus(-r).mean() + F.softplus(f).mean()
        if self.mode == "lsgan":
            return (r - 1.0).square().mean() + f.square().mean()
        if self.mode == "hinge":
            return F.relu(1.0 - r).mean() + F.relu(1.0 + f).mean()
        return f.mean() - r.mean()  # wgan-gp: minimises -(E D(r) - E D(f))

    def __repr__(self) -> str:
        return f"GANLoss(mode={self.mode!r}, n_critic={self.n_critic}, gp_lambda={self.gp_lambda})"


def _scores(pred: torch.Tensor, name: str) -> torch.Tensor:
    if not isinstance(pred, torch.Tensor) or not pred.is_floating_point() or pred.ndim < 1:
        raise ValueError(f"{name} must be a float tensor (B, ...) of discriminator scores, got "
                         f"{type(pred).__name__} {getattr(pred, 'shape', '')}")
    return pred.float()


def check_critic_norm(critic: nn.Module) -> None:
    """Raise ValueError if `critic` contains batch norm, which a WGAN-GP critic must not use: the
    penalty constrains the gradient of each sample's score w.r.t. that sample, and batch norm makes
    every score depend on the whole batch (Gulrajani et al. 2017, Sec. 4)."""
    bad = [name or type(critic).__name__ for name, m in critic.named_modules()
           if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    if bad:
        raise ValueError(f"wgan-gp critic has BatchNorm layers ({', '.join(bad[:4])}"
                         f"{', ...' if len(bad) > 4 else ''}): batch norm couples the samples of a "
                         "batch and breaks the per-sample gradient penalty; build the "
                         "discriminator with norm='instance', 'layer' or 'none' (e.g. "
                         "model.discriminator.norm=instance)")


def critic_gradient_norm(critic: nn.Module, x: torch.Tensor, condition: torch.Tensor | None = None,
                         create_graph: bool = True) -> torch.Tensor:
    """Resolution-independent gradient norm g(x) = sqrt(P) * ||grad_x mean_p D_p(cat(c, x))||_2
    (module docstring), one value per sample: (B,) float32, same device as `x`.

    `x` (B, C, H, W) float must have ``requires_grad``; `condition` (B, Cc, H, W) is concatenated in
    front along channels (pix2pix's conditional discriminator) and is not differentiated. The caller
    controls precision (`gradient_penalty` runs this in fp32 with autocast off).
    """
    inp = x if condition is None else torch.cat([condition, x], dim=1)
    out = critic(inp)
    if out.shape[0] != x.shape[0]:
        raise ValueError(f"critic returned batch {out.shape[0]} for batch {x.shape[0]}")
    out = out.float().reshape(out.shape[0], -1)  # (B, P)
    patches = out.shape[1]
    score = out.mean(dim=1)  # (B,), the loss's reduction
    (grad,) = torch.autograd.grad(score.sum(), x, create_graph=create_graph)
    sq = grad.float().reshape(grad.shape[0], -1).square().sum(dim=1)  # ||grad s||^2
    return torch.sqrt(patches * sq + 1e-12)  # sqrt(P) ||grad s||; eps keeps d/dgrad finite at 0


def gradient_penalty(critic: nn.Module, real: torch.Tensor, fake: torch.Tensor,
                     condition: torch.Tensor | None = None, lambda_gp: float = 10.0,
                     generator: torch.Generator | None = None) -> torch.Tensor:
    """WGAN-GP penalty lambda * mean_b (g(x_hat_b) - 1)^2 on random interpolates
    x_hat = a * real + (1 - a) * fake, a ~ U(0, 1) per sample (Gulrajani et al. 2017, Eq. 3), with
    g the resolution-independent norm of `critic_gradient_norm`.

    Args:
        critic: discriminator without batch norm (`check_critic_norm` is enforced), fp32 weights.
        real, fake: (B, C, H, W) images, same shape/device; both are detached (critic step).
        condition: optional (B, Cc, H, W) input image of a conditional critic; it is concatenated
            in front of x_hat and held fixed.
        lambda_gp: penalty weight (> 0).
        generator: optional torch.Generator (on the images' device) for the interpolation weights.

    Returns a differentiable fp32 scalar (graph through the critic's weights, create_graph=True).
    Mixed precision: everything here runs in fp32 with autocast disabled, and the gradient comes
    from torch.autograd.grad on the unscaled score, so neither autocast (bf16/fp16) nor a
    GradScaler's loss scale enters the penalty; the returned value may then be added to the
    critic loss and scaled as usual.
    """
    check_critic_norm(critic)
    if real.shape != fake.shape or real.ndim != 4:
        raise ValueError(f"real and fake must be (B, C, H, W) of the same shape, got "
                         f"{tuple(real.shape)} and {tuple(fake.shape)}")
    if real.device != fake.device:
        raise ValueError(f"real on {real.device} but fake on {fake.device}")
    if condition is not None and (condition.ndim != 4 or condition.shape[0] != real.shape[0]
                                  or condition.shape[2:] != real.shape[2:]):
        raise ValueError(f"condition must be (B, Cc, H, W) matching real {tuple(real.shape)}, got "
                         f"{tuple(condition.shape)}")
    if not lambda_gp > 0:
        raise ValueError(f"lambda_gp must be > 0, got {lambda_gp}")
    low = sorted({str(p.dtype) for p in critic.parameters() if p.dtype != torch.float32})
    if low:
        raise ValueError(f"gradient_penalty needs fp32 critic weights, got {low}; train with "
                         "mixed precision (bf16-mixed / 16-mixed), not bf16-true / 16-true")
    with torch.autocast(device_type=real.device.type, enabled=False):
        real32, fake32 = real.detach().float(), fake.detach().float()
        alpha = torch.rand((real.shape[0], 1, 1, 1), generator=generator, device=real.device)
        x_hat = (alpha * real32 + (1.0 - alpha) * fake32).requires_grad_(True)  # (B, C, H, W)
        cond = None if condition is None else condition.detach().float()
        norm = critic_gradient_norm(critic, x_hat, cond, create_graph=True)  # (B,)
        return lambda_gp * (norm - 1.0).square().mean()


def temporal_change_loss(output: torch.Tensor, output_next: torch.Tensor, target: torch.Tensor,
                         target_next: torch.Tensor) -> torch.Tensor:
    """mean |(G(A_t+1) - G(A_t)) - (B_t+1 - B_t)| over batch, channels and pixels: the output's
    frame-to-frame change against the target's (L1), the training form of the `tchange` metric
    (fluidgan.metrics.temporal_change_error; here in the networks' [-1, 1] range, so 2x tchange).

    All four: (N, C, H, W), any float dtype (bf16 under autocast) and one device; computed in fp32,
    returns an fp32 scalar. 0 when the output changes exactly as the target does, whatever its
    constant-in-time error.
    """
    shapes = {tuple(x.shape) for x in (output, output_next, target, target_next)}
    if len(shapes) != 1 or output.ndim != 4:
        raise ValueError(f"temporal_change_loss needs four (N, C, H, W) tensors of one shape, got "
                         f"{[tuple(x.shape) for x in (output, output_next, target, target_next)]}")
    change_out = output_next.float() - output.float()  # (N, C, H, W)
    change_target = target_next.float() - target.float()
    return (change_out - change_target).abs().mean()
