# Export round trips: TorchScript and ONNX files reproduce the eager generator within 1e-4 (fp32),
# and a wrong file is caught.
import json

import pytest
import torch
from torch import nn

from fluidgan.export import (
    ExportMismatchError,
    check_onnx,
    check_torchscript,
    export_generator,
    export_onnx,
    export_torchscript,
)


class TinyUnet(nn.Module):
    """Two-level encoder/decoder with a skip, InstanceNorm, LeakyReLU, ConvTranspose, Tanh: the ops
    of the project's generators."""

    def __init__(self, c=3, w=8):
        super().__init__()
        self.down = nn.Sequential(nn.Conv2d(c, w, 4, 2, 1), nn.LeakyReLU(0.2))
        self.mid = nn.Sequential(nn.Conv2d(w, w, 3, 1, 1), nn.InstanceNorm2d(w), nn.ReLU())
        self.up = nn.Sequential(nn.ConvTranspose2d(2 * w, c, 4, 2, 1), nn.Tanh())

    def forward(self, x):
        d = self.down(x)
        return self.up(torch.cat([d, self.mid(d)], 1))


def _net(seed=0):
    torch.manual_seed(seed)
    return TinyUnet().eval()


def test_round_trips_within_1e_4(tmp_path):
    net = _net()
    x = torch.rand(1, 3, 32, 32, generator=torch.Generator().manual_seed(1)) * 2 - 1
    checks = export_generator(net, x, tmp_path, name="g")
    assert {c.format for c in checks} == {"torchscript", "onnx"}
    for c in checks:
        assert c.max_abs_error <= 1e-4, c
    meta = json.loads((tmp_path / "g.export.json").read_text())
    assert meta["input_shape"] == [1, 3, 32, 32]
    # the exported files also hold on an input they were not traced with (same shape)
    x2 = torch.rand(1, 3, 32, 32, generator=torch.Generator().manual_seed(2)) * 2 - 1
    assert check_torchscript(tmp_path / "g.pt", net, x2).max_abs_error <= 1e-4
    assert check_onnx(tmp_path / "g.onnx", net, x2).max_abs_error <= 1e-4
    assert not list(tmp_path.glob(".*tmp")), "temporary files left behind"


def test_mismatch_is_caught(tmp_path):
    x = torch.rand(1, 3, 16, 16) * 2 - 1
    export_torchscript(_net(0), x, tmp_path / "a.pt")
    export_onnx(_net(0), x, tmp_path / "a.onnx")
    other = _net(1)  # different weights: the files must not pass as this network
    with pytest.raises(ExportMismatchError, match="differs from the eager model"):
        check_torchscript(tmp_path / "a.pt", other, x)
    with pytest.raises(ExportMismatchError, match="differs from the eager model"):
        check_onnx(tmp_path / "a.onnx", other, x)


def test_bad_input_named(tmp_path):
    with pytest.raises(ValueError, match=r"\(B,C,H,W\)"):
        export_torchscript(_net(), torch.rand(3, 16, 16), "/tmp/never.pt")
    with pytest.raises(ValueError, match="fp32"):
        export_torchscript(_net(), torch.rand(1, 3, 16, 16, dtype=torch.float64), "/tmp/never.pt")
    with pytest.raises(ValueError, match=r"formats has unknown entries \['tflite'\]"):
        export_generator(_net(), torch.rand(1, 3, 16, 16), tmp_path / "out", formats=("torchscript", "tflite"))
    assert not (tmp_path / "out").exists()  # refused before anything was written


def test_export_checkpoint_both_module_kinds(tmp_path):
    from test_compare_fixtures import make_tiny_checkpoint

    from fluidgan.export import export_checkpoint

    for kind in ("pix2pix", "cyclegan"):
        make_tiny_checkpoint(tmp_path / f"{kind}.ckpt", kind, "raytrace")
        checks = export_checkpoint(tmp_path / f"{kind}.ckpt", tmp_path / kind, resolution=32)
        assert all(c.max_abs_error <= 1e-4 for c in checks), checks
        meta = json.loads((tmp_path / kind / "generator.export.json").read_text())
        assert meta["model"] == kind and len(meta["checks"]) == 2
