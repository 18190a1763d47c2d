# Procedural stand-in for rendered pairs (tests, fast_dev_run, benchmarks): B = smooth random blobs,
# A = B with stochastic fragment dropout and noise, the same batch dict as FluidPairDataModule.
"""SyntheticPairDataModule: tiny deterministic image pairs with the fluid-pair batch contract."""
from __future__ import annotations

import lightning as L
import torch
from torch.utils.data import DataLoader, Dataset


def synthetic_pair(index: int, resolution: int, seed: int, discard_probability: float = 0.5,
                   blobs: int = 6) -> dict[str, torch.Tensor]:
    """One sample, a deterministic function of (index, seed): {"A", "B": float32 (3, H, W) in [-1, 1],
    "mask": float32 (1, H, W) in {0, 1}}. B is a sum of `blobs` Gaussian bumps, coloured like the
    normals/depth encoding (background -1 outside the mask); A keeps each mask pixel of B with
    probability 1 - `discard_probability` (discarded pixels are background) plus 0.05 noise."""
    g = torch.Generator().manual_seed(seed * 1_000_003 + index)
    H = W = resolution
    y, x = torch.meshgrid(torch.linspace(0, 1, H), torch.linspace(0, 1, W), indexing="ij")
    centres = torch.rand(blobs, 2, generator=g) * 0.6 + 0.2
    radii = torch.rand(blobs, generator=g) * 0.08 + 0.06
    field = sum(torch.exp(-((x - c[0]) ** 2 + (y - c[1]) ** 2) / (2 * r ** 2))
                for c, r in zip(centres, radii))  # (H, W)
    mask = (field > 0.5).float()
    gy, gx = torch.gradient(field)
    colour = torch.stack([0.5 + 4.0 * gx, 0.5 - 4.0 * gy, 0.3 + 0.5 * field.clamp(max=1.4)]).clamp(0, 1)
    B = torch.where(mask.bool(), colour, torch.zeros(())) * 2 - 1  # (3, H, W) in [-1, 1]
    keep = (torch.rand(H, W, generator=g) >= discard_probability).float() * mask
    A = (torch.where(keep.bool(), colour, torch.zeros(())) * 2 - 1
         + 0.05 * torch.randn(3, H, W, generator=g)).clamp(-1, 1)
    return {"A": A, "B": B, "mask": mask[None]}


class SyntheticPairs(Dataset):
    """`length` synthetic pairs; unpaired (``paired=False``) draws B from a shuffled index;
    ``fixed=True`` returns pair 0 at every index."""

    def __init__(self, length: int, resolution: int, seed: int, paired: bool = True,
                 discard_probability: float = 0.5, fixed: bool = False):
        if length < 1 or resolution < 8:
            raise ValueError(f"need length >= 1 and resolution >= 8, got {length}, {resolution}")
        self.length, self.resolution, self.seed = length, resolution, seed
        self.discard_probability, self.fixed = discard_probability, fixed
        self.perm = (torch.arange(length) if paired
                     else torch.randperm(length, generator=torch.Generator().manual_seed(seed + 7)))

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        if self.fixed:
            return synthetic_pair(0, self.resolution, self.seed, self.discard_probability)
        a = synthetic_pair(i, self.resolution, self.seed, self.discard_probability)
        if self.perm[i] == i:
            return a
        b = synthetic_pair(int(self.perm[i]), self.resolution, self.seed, self.discard_probability)
        return {"A": a["A"], "B": b["B"], "mask": b["mask"]}


class SyntheticPairDataModule(L.LightningDataModule):
    """Synthetic pairs at `resolution` x `resolution`: `num_train` training samples (unpaired when
    ``paired=False``), `num_val` paired validation samples with another seed. Batches are dicts of
    float32 CPU tensors: "A", "B" (N, 3, H, W) in [-1, 1] and "mask" (N, 1, H, W).
    ``fixed_pair=True`` repeats sample 0 (overfitting checks)."""

    def __init__(self, resolution: int = 32, num_train: int = 16, num_val: int = 4,
                 batch_size: int = 2, num_workers: int = 0, paired: bool = True, seed: int = 0,
                 discard_probability: float = 0.5, fixed_pair: bool = False, target: str = "normals"):
        super().__init__()
        if batch_size < 1 or num_workers < 0:
            raise ValueError(f"need batch_size >= 1 and num_workers >= 0, got {batch_size}, {num_workers}")
        self.save_hyperparameters()

    def setup(self, stage: str | None = None) -> None:
        hp = self.hparams
        self.train_set = SyntheticPairs(hp.num_train, hp.resolution, hp.seed, hp.paired,
                                        hp.discard_probability, fixed=hp.fixed_pair)
        self.val_set = SyntheticPairs(hp.num_val, hp.resolution,
                                      hp.seed if hp.fixed_pair else hp.seed + 1000, True,
                                      hp.discard_probability, fixed=hp.fixed_pair)

    def train_dataloader(self) -> DataLoader:
        return DataLoader(self.train_set, batch_size=self.hparams.batch_size, shuffle=True,
                          num_workers=self.hparams.num_workers, drop_last=False,
                          persistent_workers=self.hparams.num_workers > 0)

    def val_dataloader(self) -> DataLoader:
        return DataLoader(self.val_set, batch_size=self.hparams.batch_size, shuffle=False,
                          num_workers=self.hparams.num_workers)

