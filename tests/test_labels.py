# Labelled pixel grids (issue 13 s.3): the training image grid and the render preview name their columns;
# the label text stays inside its cell and the image cells keep their pixels.
import numpy as np
import torch

from fluidgan.callbacks import image_grid, labelled_grid
from fluidgan.report import LABEL_HEIGHT, label_strip


def test_label_text_stays_in_its_cell():
    strip = label_strip(100, [(2, 32, "input"), (36, 32, "a very long label that overflows")])
    assert strip.shape == (LABEL_HEIGHT, 100, 3) and strip.dtype == np.float32
    dark = (strip < 0.5).any(axis=(0, 2))
    assert dark[2:34].any() and dark[36:68].any()
    assert not dark[:2].any() and not dark[34:36].any() and not dark[68:].any()  # cut at the cell edge
    assert set(np.unique(strip[:, 68:])) == {1.0}


def test_labelled_grid_is_image_grid_under_a_strip():
    g = torch.Generator().manual_seed(0)
    cols = [torch.rand(2, 3, 16, 20, generator=g) for _ in range(3)]
    out = labelled_grid(cols, ["input", "output", "target"])
    ref = image_grid(cols)
    assert out.shape == (3, LABEL_HEIGHT + ref.shape[1], ref.shape[2])
    assert torch.equal(out[:, LABEL_HEIGHT:], ref)
    for j in range(3):
        assert (out[:, :LABEL_HEIGHT, 2 + j * 22:22 + j * 22] < 0.5).any()
