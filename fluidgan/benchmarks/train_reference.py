# Reference-style Pix2Pix and CycleGAN training steps: plain PyTorch, eager fp32, written the way
# junyanz/pytorch-CycleGAN-and-pix2pix runs them by default; the baseline of `bench suite=train`.
"""The reference implementation's training step, re-written on fluidgan's networks.

What is modelled (``train.py`` + ``models/{pix2pix,cycle_gan}_model.py`` + ``util/image_pool.py``
of the reference, default options):

- ``set_input``: the batch arrives as (pageable) CPU tensors from the DataLoader and is copied to the
  device with a blocking ``.to(device)`` every step (no pinned memory, no ``non_blocking``); data
  loading itself (disk, decoding, augmentation) is not modelled: the CPU batch is prebuilt.
- ``optimize_parameters``: Pix2Pix runs forward, then the D step (``set_requires_grad(D, True)``,
  ``zero_grad``, D(cat(A, G(A)).detach()) and D(cat(A, B)), ``loss_D = 0.5 (fake + real)``,
  backward, step), then the G step (``set_requires_grad(D, False)``, ``zero_grad``, GAN + 100 L1,
  backward, step). CycleGAN runs the four generator passes of ``forward``, the G step with D_A and
  D_B frozen (identity, GAN, cycle terms), then the D step with both critics on pooled fakes, each
  ``0.5 (real + fake)`` and its own backward, one optimizer step.
- Losses: ``GANLoss`` against constant target tensors (vanilla: BCEWithLogits, lsgan: MSE), L1.
- Optimizers: ``torch.optim.Adam(lr=2e-4, betas=(0.5, 0.999))`` with PyTorch's default
  implementation choice (foreach on CUDA); one for both generators, one for both critics.
- Image pool: the reference's semantics with Python's ``random`` (while filling, return the input;
  then per image with probability 1/2 return a stored image and store the new one).
- Logging: ``get_current_losses`` (``float()`` of every loss, i.e. a host read each) every
  ``print_freq`` images (``total_iters % print_freq == 0``, default 100); the visualizer's image
  saves (every 400 images) are not modelled.
- Precision and layout: fp32 weights and activations, NCHW, no autocast; ``cudnn.benchmark`` is
  set by the caller (the reference's BaseModel turns it on for its default preprocessing).
- Not modelled: ``DataParallel`` wrapping of the networks (the reference wraps them even on one GPU;
  leaving it out makes the baseline faster, i.e. the comparison conservative).

All tensors are (B, C, H, W) float32 on ``device``; networks are built by the caller.
"""
from __future__ import annotations

import random
from collections.abc import Iterable, Mapping

import torch
from torch import nn


def set_requires_grad(nets: Iterable[nn.Module], requires_grad: bool) -> None:
    """The reference's BaseModel.set_requires_grad: a Python loop over every parameter."""
    for net in nets:
        for p in net.parameters():
            p.requires_grad = requires_grad


class ReferenceImagePool:
    """util/image_pool.py: buffer of up to `pool_size` fakes, Python `random` draws."""

    def __init__(self, pool_size: int, seed: int = 0):
        self.pool_size, self.images, self.rng = pool_size, [], random.Random(seed)

    def query(self, images: torch.Tensor) -> torch.Tensor:
        if self.pool_size == 0:
            return images
        out = []
        for image in images:
            image = torch.unsqueeze(image.data, 0)  # (1, C, H, W)
            if len(self.images) < self.pool_size:
                self.images.append(image)
                out.append(image)
            elif self.rng.uniform(0, 1) > 0.5:
                k = self.rng.randint(0, self.pool_size - 1)
                out.append(self.images[k].clone())
                self.images[k] = image
            else:
                out.append(image)
        return torch.cat(out, 0)


class ReferenceGANLoss(nn.Module):
    """models/networks.py GANLoss: the criterion against a target tensor of 1s (real) or 0s (fake)."""

    def __init__(self, gan_mode: str):
        super().__init__()
        self.register_buffer("real_label", torch.tensor(1.0))
        self.register_buffer("fake_label", torch.tensor(0.0))
        if gan_mode == "lsgan":
            self.loss = nn.MSELoss()
        elif gan_mode == "vanilla":
            self.loss = nn.BCEWithLogitsLoss()
        else:
            raise ValueError(f"reference GANLoss supports vanilla | lsgan, got {gan_mode!r}")

    def forward(self, prediction: torch.Tensor, target_is_real: bool) -> torch.Tensor:
        target = (self.real_label if target_is_real else self.fake_label).expand_as(prediction)
        return self.loss(prediction, target)


class _ReferenceModel:
    loss_names: tuple[str, ...] = ()

    def __init__(self, device: torch.device | str, print_freq: int):
        self.device, self.print_freq, self.total_iters = torch.device(device), print_freq, 0
        self.logged: dict[str, float] = {}

    def set_input(self, batch: Mapping[str, torch.Tensor]) -> None:
        self.real_A = batch["A"].to(self.device)  # blocking copy from pageable memory
        self.real_B = batch["B"].to(self.device)

    def losses(self) -> dict[str, torch.Tensor]:
        """The loss tensors of the last step (detached), by the reference's names."""
        return {n: getattr(self, f"loss_{n}").detach() for n in self.loss_names}

    def get_current_losses(self) -> dict[str, float]:
        return {n: float(getattr(self, f"loss_{n}")) for n in self.loss_names}

    def train_step(self, batch: Mapping[str, torch.Tensor]) -> None:
        """One iteration of the reference's train.py inner loop (data loading excluded)."""
        self.total_iters += batch["A"].shape[0]
        self.set_input(batch)
        self.optimize_parameters()
        if self.total_iters % self.print_freq == 0:
            self.logged = self.get_current_losses()

    def optimize_parameters(self) -> None:
        raise NotImplementedError


class ReferencePix2Pix(_ReferenceModel):
    """models/pix2pix_model.py with G (A -> B) and the conditional critic D on cat(A, B)."""

    loss_names = ("G_GAN", "G_L1", "D_real", "D_fake")

    def __init__(self, netG: nn.Module, netD: nn.Module, device, *, gan_mode: str = "vanilla",
                 lambda_L1: float = 100.0, lr: float = 2e-4, beta1: float = 0.5, print_freq: int = 100):
        super().__init__(device, print_freq)
        self.netG, self.netD, self.lambda_L1 = netG, netD, lambda_L1
        self.criterionGAN = ReferenceGANLoss(gan_mode).to(self.device)
        self.criterionL1 = nn.L1Loss()
        self.optimizer_G = torch.optim.Adam(netG.parameters(), lr=lr, betas=(beta1, 0.999))
        self.optimizer_D = torch.optim.Adam(netD.parameters(), lr=lr, betas=(beta1, 0.999))

    def forward(self) -> None:
        self.fake_B = self.netG(self.real_A)

    def backward_D(self) -> None:
        fake_AB = torch.cat((self.real_A, self.fake_B), 1)
        self.loss_D_fake = self.criterionGAN(self.netD(fake_AB.detach()), False)
        real_AB = torch.cat((self.real_A, self.real_B), 1)
        self.loss_D_real = self.criterionGAN(self.netD(real_AB), True)
        self.loss_D = (self.loss_D_fake + self.loss_D_real) * 0.5
        self.loss_D.backward()

    def backward_G(self) -> None:
        fake_AB = torch.cat((self.real_A, self.fake_B), 1)
        self.loss_G_GAN = self.criterionGAN(self.netD(fake_AB), True)
        self.loss_G_L1 = self.criterionL1(self.fake_B, self.real_B) * self.lambda_L1
        self.loss_G = self.loss_G_GAN + self.loss_G_L1
        self.loss_G.backward()

    def optimize_parameters(self) -> None:
        self.forward()
        set_requires_grad([self.netD], True)
        self.optimizer_D.zero_grad()
        self.backward_D()
        self.optimizer_D.step()
        set_requires_grad([self.netD], False)
        self.optimizer_G.zero_grad()
        self.backward_G()
        self.optimizer_G.step()


class ReferenceCycleGAN(_ReferenceModel):
    """models/cycle_gan_model.py: G_A: A -> B, G_B: B -> A, D_A judges B, D_B judges A."""

    loss_names = ("D_A", "G_A", "cycle_A", "idt_A", "D_B", "G_B", "cycle_B", "idt_B")

    def __init__(self, netG_A: nn.Module, netG_B: nn.Module, netD_A: nn.Module, netD_B: nn.Module,
                 device, *, gan_mode: str = "lsgan", lambda_A: float = 10.0, lambda_B: float = 10.0,
                 lambda_identity: float = 0.5, pool_size: int = 50, lr: float = 2e-4,
                 beta1: float = 0.5, print_freq: int = 100, seed: int = 0):
        super().__init__(device, print_freq)
        self.netG_A, self.netG_B, self.netD_A, self.netD_B = netG_A, netG_B, netD_A, netD_B
        self.lambda_A, self.lambda_B, self.lambda_idt = lambda_A, lambda_B, lambda_identity
        self.fake_A_pool = ReferenceImagePool(pool_size, seed)
        self.fake_B_pool = ReferenceImagePool(pool_size, seed + 1)
        self.criterionGAN = ReferenceGANLoss(gan_mode).to(self.device)
        self.criterionCycle, self.criterionIdt = nn.L1Loss(), nn.L1Loss()
        g_params = list(netG_A.parameters()) + list(netG_B.parameters())
        d_params = list(netD_A.parameters()) + list(netD_B.parameters())
        self.optimizer_G = torch.optim.Adam(g_params, lr=lr, betas=(beta1, 0.999))
        self.optimizer_D = torch.optim.Adam(d_params, lr=lr, betas=(beta1, 0.999))

    def forward(self) -> None:
        self.fake_B = self.netG_A(self.real_A)
        self.rec_A = self.netG_B(self.fake_B)
        self.fake_A = self.netG_B(self.real_B)
        self.rec_B = self.netG_A(self.fake_A)

    def backward_D_basic(self, netD: nn.Module, real: torch.Tensor, fake: torch.Tensor) -> torch.Tensor:
        loss_D_real = self.criterionGAN(netD(real), True)
        loss_D_fake = self.criterionGAN(netD(fake.detach()), False)
        loss_D = (loss_D_real + loss_D_fake) * 0.5
        loss_D.backward()
        return loss_D

    def backward_G(self) -> None:
        if self.lambda_idt > 0:
            self.idt_A = self.netG_A(self.real_B)
            self.loss_idt_A = self.criterionIdt(self.idt_A, self.real_B) * self.lambda_B * self.lambda_idt
            self.idt_B = self.netG_B(self.real_A)
            self.loss_idt_B = self.criterionIdt(self.idt_B, self.real_A) * self.lambda_A * self.lambda_idt
        else:
            self.loss_idt_A = self.loss_idt_B = torch.zeros((), device=self.device)
        self.loss_G_A = self.criterionGAN(self.netD_A(self.fake_B), True)
        self.loss_G_B = self.criterionGAN(self.netD_B(self.fake_A), True)
        self.loss_cycle_A = self.criterionCycle(self.rec_A, self.real_A) * self.lambda_A
        self.loss_cycle_B = self.criterionCycle(self.rec_B, self.real_B) * self.lambda_B
        self.loss_G = (self.loss_G_A + self.loss_G_B + self.loss_cycle_A + self.loss_cycle_B
                       + self.loss_idt_A + self.loss_idt_B)
        self.loss_G.backward()

    def optimize_parameters(self) -> None:
        self.forward()
        set_requires_grad([self.netD_A, self.netD_B], False)
        self.optimizer_G.zero_grad()
        self.backward_G()
        self.optimizer_G.step()
        set_requires_grad([self.netD_A, self.netD_B], True)
        self.optimizer_D.zero_grad()
        self.loss_D_A = self.backward_D_basic(self.netD_A, self.real_B, self.fake_B_pool.query(self.fake_B))
        self.loss_D_B = self.backward_D_basic(self.netD_B, self.real_A, self.fake_A_pool.query(self.fake_A))
        self.optimizer_D.step()
