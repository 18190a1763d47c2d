# Tests of the GAN losses against float64 hand formulas and of the WGAN-GP penalty against the
# analytic gradient norm of linear critics, across resolutions and under bf16 autocast.
import math

import pytest
import torch
from omegaconf import OmegaConf
from torch import nn

from fluidgan.models.losses import GANLoss, check_critic_norm, critic_gradient_norm, gradient_penalty
from fluidgan.models.networks import NLayerDiscriminator, PixelDiscriminator

REAL = [2.0, -0.5, 0.25, 3.5, -1.7, 0.0]
FAKE = [-1.5, 0.8, -0.1, 0.6, -3.0, 1.2]


def _mean(v):
    return sum(v) / len(v)


def _softplus(z):
    return math.log1p(math.exp(z))


# float64 hand formulas, (discriminator, generator)
HAND = {
    "vanilla": (_mean([-math.log(1 / (1 + math.exp(-r))) for r in REAL])
                + _mean([-math.log(1 - 1 / (1 + math.exp(-f))) for f in FAKE]),
                _mean([-math.log(1 / (1 + math.exp(-f))) for f in FAKE])),
    "lsgan": (_mean([(r - 1) ** 2 for r in REAL]) + _mean([f ** 2 for f in FAKE]),
              _mean([(f - 1) ** 2 for f in FAKE])),
    "hinge": (_mean([max(0.0, 1 - r) for r in REAL]) + _mean([max(0.0, 1 + f) for f in FAKE]),
              -_mean(FAKE)),
    "wgan-gp": (_mean(FAKE) - _mean(REAL), -_mean(FAKE)),
}


@pytest.mark.parametrize("mode", list(HAND))
def test_loss_values_match_float64_formula(mode):
    loss = GANLoss(mode)
    # (B=2, 1, 1, 3) patch maps: the reduction is the mean over patches and batch
    real = torch.tensor(REAL, dtype=torch.float32).reshape(2, 1, 1, 3)
    fake = torch.tensor(FAKE, dtype=torch.float32).reshape(2, 1, 1, 3)
    d_hand, g_hand = HAND[mode]
    assert loss.discriminator_loss(real, fake).item() == pytest.approx(d_hand, rel=1e-6, abs=1e-7)
    assert loss.generator_loss(fake).item() == pytest.approx(g_hand, rel=1e-6, abs=1e-7)
    # bf16 scores are promoted to fp32 before the loss
    assert loss.generator_loss(fake.bfloat16()).dtype == torch.float32


@pytest.mark.parametrize("mode", list(HAND))
def test_loss_signs(mode):
    """Every discriminator loss falls as real scores rise and fake scores fall; every generator
    loss falls as fake scores rise (scores in (0, 1): inside the hinge margin, between the lsgan
    targets)."""
    loss = GANLoss(mode)
    real = torch.tensor([[0.3, -0.4]], requires_grad=True)
    fake = torch.tensor([[0.2, 0.5]], requires_grad=True)
    loss.discriminator_loss(real, fake).backward()
    assert (real.grad < 0).all() and (fake.grad > 0).all()
    fake.grad = None
    loss.generator_loss(fake).backward()
    assert (fake.grad < 0).all()


def test_defaults_and_bad_settings():
    assert GANLoss("vanilla").default_betas == (0.5, 0.999)
    assert GANLoss("hinge").n_critic == 1 and not GANLoss("lsgan").uses_gradient_penalty
    w = GANLoss("wgan-gp")
    assert w.default_betas == (0.0, 0.9) and w.n_critic == 5 and w.gp_lambda == 10.0
    assert GANLoss("wgan-gp", n_critic=3).n_critic == 3
    with pytest.raises(ValueError, match="mode"):
        GANLoss("wgan")
    with pytest.raises(ValueError, match="gp_lambda > 0"):
        GANLoss("wgan-gp", gp_lambda=0)
    with pytest.raises(ValueError, match="n_critic"):
        GANLoss("wgan-gp", n_critic=0)


def test_loss_configs_agree_with_class():
    for name in ("vanilla", "lsgan", "hinge", "wgan_gp"):
        cfg = OmegaConf.load(f"conf/loss/{name}.yaml")
        loss = GANLoss(cfg.mode, n_critic=cfg.n_critic, gp_lambda=cfg.gp_lambda)
        assert tuple(cfg.betas) == loss.default_betas and cfg.lr > 0


def _conv1x1(weight, bias=0.1):
    conv = nn.Conv2d(len(weight), 1, 1)
    with torch.no_grad():
        conv.weight.copy_(torch.tensor(weight).reshape(1, -1, 1, 1))
        conv.bias.fill_(bias)
    return conv


@pytest.mark.parametrize("size", [16, 32])
def test_penalty_linear_critic_is_analytic_at_every_resolution(size):
    """D_p = w.x_p + b per pixel, score = mean over patches: g = ||w|| exactly, so the penalty is
    lambda (||w|| - 1)^2 at 16x16 and at 32x32."""
    w = [0.3, -1.2, 0.7]
    analytic = 10.0 * (math.sqrt(sum(v * v for v in w)) - 1.0) ** 2
    g = torch.Generator().manual_seed(size)
    real = torch.rand(3, 3, size, size, generator=g)
    fake = torch.rand(3, 3, size, size, generator=g)
    pen = gradient_penalty(_conv1x1(w), real, fake, lambda_gp=10.0)
    assert pen.item() == pytest.approx(analytic, rel=1e-5)


def test_penalty_conditional_critic_differentiates_image_only():
    """Conditional critic on cat(condition, x): only the image weights enter the norm."""
    w_cond, w_img = [2.0, -1.0, 0.5], [0.6, 0.2, -0.9]
    critic = _conv1x1(w_cond + w_img)
    real, fake, cond = torch.rand(2, 3, 16, 16), torch.rand(2, 3, 16, 16), torch.rand(2, 3, 16, 16)
    analytic = 10.0 * (math.sqrt(sum(v * v for v in w_img)) - 1.0) ** 2
    pen = gradient_penalty(critic, real, fake, condition=cond)
    assert pen.item() == pytest.approx(analytic, rel=1e-5)


def test_penalty_single_output_critic_is_the_paper_formula():
    """P = 1 (flatten + linear): g is the plain ||grad D|| = ||w|| of Gulrajani et al."""
    critic = nn.Sequential(nn.Flatten(), nn.Linear(3 * 8 * 8, 1))
    w = critic[1].weight.detach().double()
    analytic = 10.0 * (w.norm().item() - 1.0) ** 2
    pen = gradient_penalty(critic, torch.rand(4, 3, 8, 8), torch.rand(4, 3, 8, 8))
    assert pen.item() == pytest.approx(analytic, rel=1e-5)


def test_norm_of_strided_patch_critic_is_resolution_independent():
    """A linear 4x4 stride-2 patch critic: the raw norm of the mean-over-patches score halves per
    doubling of the size (1/sqrt(P)), the normalized norm converges (boundary effects only)."""
    torch.manual_seed(0)
    critic = nn.Conv2d(3, 1, 4, stride=2, padding=1, bias=False)
    norms = []
    for size in (32, 64):
        x = torch.rand(1, 3, size, size, requires_grad=True)
        norms.append(critic_gradient_norm(critic, x).item())
    assert norms[1] == pytest.approx(norms[0], rel=0.05)
    # float64 reference: g^2 = ||sum_p k_p||^2 / P, k_p the kernel placed at patch p
    k = critic.weight.detach().double()
    for size, got in zip((32, 64), norms):
        ones = torch.ones(1, 1, size // 2, size // 2, dtype=torch.float64)
        grad_sum = torch.nn.functional.conv_transpose2d(ones, k, stride=2, padding=1)
        assert got == pytest.approx((grad_sum.norm() / math.sqrt(ones.numel())).item(), rel=1e-5)


def test_penalty_under_bf16_autocast_matches_fp32():
    torch.manual_seed(1)
    critic = nn.Sequential(nn.Conv2d(6, 8, 3, padding=1), nn.LeakyReLU(0.2),
                           nn.Conv2d(8, 8, 3, stride=2, padding=1), nn.GroupNorm(1, 8),
                           nn.LeakyReLU(0.2), nn.Conv2d(8, 1, 3, padding=1))
    real, fake, cond = torch.rand(2, 3, 16, 16), torch.rand(2, 3, 16, 16), torch.rand(2, 3, 16, 16)

    # under autocast the generator's output arrives in bf16: the fp32 reference gets the same values
    fake_bf16 = fake.bfloat16()

    def run(autocast):
        critic.zero_grad()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
            # autocast really is active for the critic outside the penalty
            assert (critic(torch.cat([cond, real], 1)).dtype == torch.bfloat16) == autocast
            pen = gradient_penalty(critic, real, fake_bf16 if autocast else fake_bf16.float(), cond,
                                   generator=torch.Generator().manual_seed(7))
        pen.backward()
        # (the last bias does not enter an input gradient: its grad stays None)
        return pen.detach(), [p.grad.clone() for p in critic.parameters() if p.grad is not None]

    pen32, grads32 = run(False)
    pen16, grads16 = run(True)
    assert pen16.dtype == torch.float32
    assert pen16.item() == pytest.approx(pen32.item(), rel=1e-6)
    assert len(grads32) == len(grads16) == len(list(critic.parameters())) - 1
    for a, b in zip(grads32, grads16):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)


def test_batch_norm_critic_refused():
    critic = NLayerDiscriminator(input_nc=6, ndf=4, n_layers=2, norm="batch")
    with pytest.raises(ValueError, match="BatchNorm.*norm='instance'"):
        gradient_penalty(critic, torch.rand(2, 3, 32, 32), torch.rand(2, 3, 32, 32),
                         condition=torch.rand(2, 3, 32, 32))
    for norm in ("instance", "layer", "none"):
        check_critic_norm(NLayerDiscriminator(input_nc=6, ndf=4, n_layers=2, norm=norm))
        check_critic_norm(PixelDiscriminator(input_nc=6, ndf=4, norm=norm))
    with pytest.raises(ValueError, match="BatchNorm"):
        check_critic_norm(PixelDiscriminator(norm="batch"))


def test_penalty_bad_inputs():
    critic = _conv1x1([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="same shape"):
        gradient_penalty(critic, torch.rand(2, 3, 8, 8), torch.rand(2, 3, 8, 4))
    with pytest.raises(ValueError, match="fp32 critic weights"):
        gradient_penalty(critic.bfloat16(), torch.rand(2, 3, 8, 8), torch.rand(2, 3, 8, 8))
