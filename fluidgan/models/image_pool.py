# History buffer of generated images for the CycleGAN discriminators (Shrivastava et al. 2017,
# CycleGAN Sec. 4): the critic sees a mix of current and up to `pool_size` earlier fakes.
"""Image pool: half of the queried fakes are swapped for stored earlier ones once the pool is full."""
from __future__ import annotations

import torch


class ImagePool:
    """Buffer of up to `pool_size` generated images (CycleGAN uses 50).

    ``query(images)`` takes a (B, C, H, W) batch of fakes (detached; any device/dtype) and returns a
    batch of the same shape: while the pool is filling, every image is stored and returned as is;
    once full, each image is, with probability 1/2, returned as is, otherwise swapped for a random
    stored image, which the new one replaces. ``pool_size = 0`` returns the input unchanged. The
    draws come from a private ``torch.Generator`` seeded with `seed`, so runs repeat exactly.
    ``state_dict()`` (stored images and the generator state, tensors only) goes into checkpoints, so
    a resumed run draws what the uninterrupted one would have.
    """

    def __init__(self, pool_size: int = 50, seed: int = 0):
        if not isinstance(pool_size, int) or pool_size < 0:
            raise ValueError(f"pool_size must be an int >= 0, got {pool_size!r}")
        self.pool_size = pool_size
        self.images: list[torch.Tensor] = []
        self._rng = torch.Generator().manual_seed(seed)

    def __len__(self) -> int:
        return len(self.images)

    def query(self, images: torch.Tensor) -> torch.Tensor:
        if images.ndim != 4:
            raise ValueError(f"ImagePool.query expects a (B, C, H, W) batch, got shape {tuple(images.shape)}")
        images = images.detach()
        if self.pool_size == 0:
            return images
        out = []
        for image in images:
            image = image.unsqueeze(0)  # (1, C, H, W)
            if len(self.images) < self.pool_size:
                self.images.append(image.clone())
                out.append(image)
            elif torch.rand((), generator=self._rng).item() < 0.5:
                out.append(image)
            else:
                k = int(torch.randint(len(self.images), (), generator=self._rng))
                out.append(self.images[k].to(image.device, image.dtype))  # restored ones sit on the CPU
                self.images[k] = image.clone()
        return torch.cat(out, 0)

    def state_dict(self) -> dict:
        """{"images": list of (1, C, H, W) tensors, "rng": the generator's state (uint8 tensor)}."""
        return {"images": [im.detach().cpu() for im in self.images], "rng": self._rng.get_state()}

    def load_state_dict(self, state: dict) -> None:
        images = list(state["images"])
        if len(images) > self.pool_size:
            raise ValueError(f"image pool state holds {len(images)} images, more than pool_size "
                             f"{self.pool_size}")
        self.images = [im.clone() for im in images]
        self._rng.set_state(state["rng"])
