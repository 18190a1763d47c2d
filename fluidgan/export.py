# Exports a generator (any torch.nn.Module image-to-image network) to TorchScript and ONNX and checks
# each exported file numerically against the eager model on the same input (fp32, max abs error).
"""Generator export.

    python -m fluidgan.export ckpt=runs/x/last.ckpt out=runs/export resolution=512

or from Python:

    from fluidgan.export import export_generator
    report = export_generator(netG, torch.rand(1, 3, 256, 256) * 2 - 1, "runs/export")

ONNX files are checked with onnxruntime when it is installed (extra ``export``), otherwise with
``onnx.reference.ReferenceEvaluator`` (exact but slow; fine for small inputs).

A checkpoint's exported module takes its network's input as training built it, (1,C,H,W) in [-1,1]
with the channels of `fluidgan.chain.input_channels` (impostor nx, ny, depth; then the mesh mask
with data.input.meshes, in {-1, 1}; the background with data.background_input; the 6 environment
channels with data.environment_input); generator.export.json lists them (``input_channels``) and the
numeric check runs on a seeded random input of that layout (the mesh mask channel drawn from
{-1, 1}). The output is (1,3,H,W) in [-1,1] (normals/depth encoding or display sRGB). A fluid-only
network (model.fluid_only) is exported, by default (``fluid_output=composite``), as `FluidComposite`:
the generator followed by the composite ``alpha * fluid + (1 - alpha) * background`` over its
input's background channels (`fluidgan.models.fluid`), i.e. the image it renders, 3 channels;
``fluid_output=raw`` exports the bare generator, whose 4 channels are fluid sRGB and coverage
(alpha = (c3 + 1) / 2). ``output_channels`` in the json says which. The background channels come
from outside the module; ``background`` in the json says what they must hold: ``environment`` (the
environment along each primary ray, `fluidgan.render.shading.environment_background`) or, for a
network trained with data.background_meshes=true, ``scene_without_fluid`` (the scene meshes shaded by
the tracer over the environment, `fluidgan.render.background.raytrace_background`, with the
``trace_options`` the json lists); null without background channels.
"""
from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import OmegaConf

from fluidgan import validate as v
from fluidgan.chain import background_meshes, conditioning, fluid_only, input_channels, trace_options
from fluidgan.checkpoints import CheckpointError
from fluidgan.logs import configure as configure_logs
from fluidgan.models.fluid import composite_output
from fluidgan.pretrained import PREFIX, resolve_generator
from fluidgan.report import atomic_path, write_atomic

DEFAULT_ATOL = 1e-4
FORMATS = ("torchscript", "onnx")
FLUID_OUTPUTS = ("composite", "raw")   # what a fluid-only checkpoint's export returns (module docstring)
MASK_CHANNELS = ("mesh_mask",)        # binary input channels: the example draws them from {-1, 1}


class FluidComposite(torch.nn.Module):
    """A fluid-only generator with its compositing: x (B,C,H,W) in [-1,1] -> generator (B,4,H,W) ->
    alpha * fluid + (1 - alpha) * x[:, background:background + 3] (B,3,H,W) in [-1,1]
    (`fluidgan.models.fluid.composite_output`), what the training module's forward and the real-time
    renderer compute. background: index of the input's first background channel."""

    def __init__(self, generator: torch.nn.Module, background: int):
        super().__init__()
        self.generator, self.background = generator, int(background)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return composite_output(self.generator(x), x[:, self.background:self.background + 3])


class ExportMismatchError(RuntimeError):
    """An exported model disagrees with the eager model by more than the tolerance."""


@dataclass
class ExportCheck:
    """Result of comparing one exported file with the eager model on one input."""

    format: str           # "torchscript" | "onnx"
    path: str
    max_abs_error: float  # max |exported - eager| over all output elements
    atol: float
    evaluator: str        # what ran the exported file


def _check_example(generator: torch.nn.Module, example: torch.Tensor) -> None:
    if not isinstance(generator, torch.nn.Module):
        raise TypeError(f"generator must be a torch.nn.Module, got {type(generator).__name__}")
    if not isinstance(example, torch.Tensor) or example.ndim != 4:
        got = tuple(example.shape) if isinstance(example, torch.Tensor) else type(example).__name__
        raise ValueError(f"example must be a (B,C,H,W) tensor, got {got}")
    if example.dtype != torch.float32:
        raise ValueError(f"export is checked in fp32; example dtype is {example.dtype}")


@torch.no_grad()
def _eager(generator: torch.nn.Module, example: torch.Tensor) -> np.ndarray:
    return generator(example).detach().cpu().numpy()


def export_torchscript(generator: torch.nn.Module, example: torch.Tensor, path: str | os.PathLike,
                       method: str = "trace") -> Path:
    """Write `generator` (put in eval mode) as TorchScript to `path` (atomic).

    example: (B,C,H,W) float32 on the generator's device, the input used for tracing.
    method: "trace" (torch.jit.trace, works for every feed-forward generator) or "script".
    """
    _check_example(generator, example)
    if method not in ("trace", "script"):
        raise ValueError(f"method must be 'trace' or 'script', got {method!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    generator = generator.eval()
    with torch.no_grad():
        module = torch.jit.trace(generator, example) if method == "trace" else torch.jit.script(generator)
    with atomic_path(path) as tmp:
        torch.jit.save(module, str(tmp))
    return path


def export_onnx(generator: torch.nn.Module, example: torch.Tensor, path: str | os.PathLike,
                opset: int | None = None) -> Path:
    """Write `generator` (eval mode) as ONNX to `path` (atomic), input "input", output "output".

    The graph has the static shape of `example` (B,C,H,W) float32: export once per resolution.
    opset: ONNX opset version; None lets torch.onnx choose its default.
    """
    _check_example(generator, example)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    generator = generator.eval()
    with atomic_path(path, suffix=".onnx") as tmp:
        kwargs = dict(input_names=["input"], output_names=["output"], dynamo=True, verbose=False,
                      external_data=False)
        if opset is not None:
            kwargs["opset_version"] = int(opset)
        with torch.no_grad():
            torch.onnx.export(generator, (example,), str(tmp), **kwargs)
        import onnx  # lazy: onnx takes ~0.7 s to import; only the onnx format's check needs it

        onnx.checker.check_model(onnx.load(str(tmp)), full_check=True)
    return path


def run_onnx(path: str | os.PathLike, example: torch.Tensor) -> tuple[np.ndarray, str]:
    """Evaluate the ONNX file at `path` on `example` (CPU, fp32). Returns (output, evaluator name):
    onnxruntime's CPU provider when installed, else onnx.reference.ReferenceEvaluator."""
    x = example.detach().cpu().numpy().astype(np.float32)
    try:
        import onnxruntime as ort  # lazy and optional: without it, onnx.reference evaluates the file
    except ImportError:
        ort = None
    if ort is not None:
        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        name = sess.get_inputs()[0].name
        return sess.run(None, {name: x})[0], f"onnxruntime {ort.__version__}"
    # lazy: onnx (~0.8 s with its reference evaluator), the fallback when onnxruntime is missing
    import onnx
    from onnx.reference import ReferenceEvaluator

    model = onnx.load(str(path))
    ev = ReferenceEvaluator(model)
    return ev.run(None, {model.graph.input[0].name: x})[0], f"onnx.reference {onnx.__version__}"


def check_torchscript(path: str | os.PathLike, generator: torch.nn.Module, example: torch.Tensor,
                      atol: float = DEFAULT_ATOL) -> ExportCheck:
    """Load the TorchScript file and compare with the eager `generator` on `example`.
    Raises ExportMismatchError when max |diff| > atol."""
    _check_example(generator, example)
    ref = _eager(generator.eval(), example)
    loaded = torch.jit.load(str(path), map_location=example.device)
    with torch.no_grad():
        got = loaded(example).detach().cpu().numpy()
    return _verdict("torchscript", path, got, ref, atol, f"torch.jit {torch.__version__}")


def check_onnx(path: str | os.PathLike, generator: torch.nn.Module, example: torch.Tensor,
               atol: float = DEFAULT_ATOL) -> ExportCheck:
    """Run the ONNX file (see `run_onnx`) and compare with the eager `generator` on `example`.
    Raises ExportMismatchError when max |diff| > atol."""
    _check_example(generator, example)
    ref = _eager(generator.eval(), example)
    got, evaluator = run_onnx(path, example)
    return _verdict("onnx", path, got, ref, atol, evaluator)


def _verdict(fmt, path, got, ref, atol, evaluator) -> ExportCheck:
    if got.shape != ref.shape:
        raise ExportMismatchError(f"{fmt} output shape {got.shape} != eager output shape {ref.shape}")
    if not np.all(np.isfinite(got)):
        raise ExportMismatchError(f"{fmt} output has non-finite values ({path})")
    err = float(np.max(np.abs(got.astype(np.float64) - ref.astype(np.float64))))
    if err > atol:
        raise ExportMismatchError(f"{fmt} export {path} differs from the eager model by {err:.3g} "
                                  f"> atol {atol:.3g}")
    return ExportCheck(fmt, str(path), err, atol, evaluator)


def export_generator(generator: torch.nn.Module, example: torch.Tensor, out_dir: str | os.PathLike,
                     formats=("torchscript", "onnx"), atol: float = DEFAULT_ATOL,
                     name: str = "generator") -> list[ExportCheck]:
    """Export `generator` to each of `formats` under `out_dir` (<name>.pt, <name>.onnx), check each
    against the eager model on `example` (fp32, raises ExportMismatchError beyond `atol`), and write
    <name>.export.json with the checks. Returns the checks. `formats` is checked before anything is
    written (an unknown entry raises ConfigError naming it)."""
    formats = v.choices(formats, "formats", FORMATS)
    _check_example(generator, example)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    checks = []
    for fmt in formats:
        if fmt == "torchscript":
            p = export_torchscript(generator, example, out / f"{name}.pt")
            checks.append(check_torchscript(p, generator, example, atol))
        else:
            p = export_onnx(generator, example, out / f"{name}.onnx")
            checks.append(check_onnx(p, generator, example, atol))
    meta = {"input_shape": list(example.shape), "checks": [asdict(c) for c in checks]}
    write_atomic(out / f"{name}.export.json", json.dumps(meta, indent=2))
    return checks


def example_input(channels: list[str], height: int, width: int, seed: int = 0) -> torch.Tensor:
    """Seeded random network input (1,C,H,W) float32 in [-1,1] with the channel layout `channels`
    (`fluidgan.chain.input_channels`): uniform, the binary channels (MASK_CHANNELS) in {-1, 1}."""
    g = torch.Generator().manual_seed(int(seed))
    x = torch.rand(1, len(channels), int(height), int(width), generator=g) * 2 - 1
    for c, name in enumerate(channels):
        if name in MASK_CHANNELS:
            x[:, c] = torch.where(x[:, c] > 0, 1.0, -1.0)
    return x


def exported_module(loaded, channels: list[str], fluid_output: str = "composite") -> tuple[torch.nn.Module, list[str]]:
    """(module to export, its output channel names) of a LoadedGenerator whose input has `channels`:
    the generator (3 outputs), or for a fluid-only network `FluidComposite` (fluid_output "composite")
    or the generator with its 4 fluid + coverage outputs ("raw")."""
    if not fluid_only(loaded):
        names = ["nx", "ny", "depth"] if loaded.target == "normals" else ["r", "g", "b"]
        return loaded.generator, names
    if fluid_output == "raw":
        return loaded.generator, ["fluid_r", "fluid_g", "fluid_b", "coverage"]
    if "background_r" not in channels:
        raise CheckpointError(f"a fluid-only network composites over background channels; its input "
                              f"{channels} has none (data.background_input=false?)")
    return FluidComposite(loaded.generator, channels.index("background_r")), ["r", "g", "b"]


def export_checkpoint(ckpt: str | os.PathLike, out_dir: str | os.PathLike, resolution=256,
                      formats=("torchscript", "onnx"), atol: float = DEFAULT_ATOL,
                      seed: int = 0, fluid_output: str = "composite") -> list[ExportCheck]:
    """Export the A-to-B generator of a Pix2Pix/CycleGAN checkpoint (fluidgan.checkpoints) at
    `resolution` (int or [width, height]), with the input channels its training config gives
    (module docstring), and check each file against the eager module on a seeded random input in
    [-1,1] (`example_input`; fp32, CPU). fluid_output: "composite" | "raw", what a fluid-only
    checkpoint's export returns. Files: <out_dir>/generator.{pt,onnx,export.json}."""
    # every argument checked before the checkpoint is read and anything is written
    formats = v.choices(formats, "formats", FORMATS)
    w, h = v.resolution(resolution)
    atol = v.number(atol, "atol", gt=0)
    seed = v.integer(seed, "seed", ge=0)
    fluid_output = v.choice(fluid_output, "fluid_output", FLUID_OUTPUTS)
    if not str(ckpt).startswith(PREFIX):
        v.existing_file(ckpt, "ckpt")
    loaded = resolve_generator(ckpt, map_location="cpu")  # a .ckpt path or "pretrained:<name>"
    channels = input_channels(loaded)
    first = next((m for m in loaded.generator.modules() if isinstance(m, torch.nn.Conv2d)), None)
    if first is not None and first.in_channels != len(channels):
        raise CheckpointError(f"ckpt {ckpt}: the generator takes {first.in_channels} input channels, its "
                              f"training config gives {len(channels)} ({channels})")
    v.network_resolution(loaded.generator, w, h, f"ckpt {ckpt} ({loaded.model} generator)")
    module, outputs = exported_module(loaded, channels, fluid_output)
    example = example_input(channels, h, w, seed)
    checks = export_generator(module.eval(), example, out_dir, formats, atol)
    meta_path = Path(out_dir) / "generator.export.json"
    meta = json.loads(meta_path.read_text())
    meta.update(checkpoint=str(ckpt), model=loaded.model, target=loaded.target,
                generator=loaded.generator_config, input_channels=channels, output_channels=outputs,
                input_range=[-1.0, 1.0], fluid_only=fluid_only(loaded),
                fluid_output=fluid_output if fluid_only(loaded) else None,
                background=_background_kind(loaded))
    if background_meshes(loaded):
        meta["trace_options"] = trace_options(loaded)
    write_atomic(meta_path, json.dumps(meta, indent=2))
    return checks


def _background_kind(loaded) -> str | None:
    """What the exported module's background channels must hold (module docstring): "environment",
    "scene_without_fluid" (data.background_meshes) or None (no background channels)."""
    if not conditioning(loaded)[0]:
        return None
    return "scene_without_fluid" if background_meshes(loaded) else "environment"


def main_from_config(cfg) -> list[ExportCheck]:
    """The export app on a composed conf/export.yaml (DictConfig or mapping); a bad setting raises
    ConfigError naming it before anything is read or written."""
    c = OmegaConf.to_container(cfg, resolve=True) if OmegaConf.is_config(cfg) else dict(cfg)
    if not c.get("ckpt") or c["ckpt"] == "???":
        raise v.ConfigError("ckpt is required: python -m fluidgan.export ckpt=path/to/last.ckpt")
    checks = export_checkpoint(c["ckpt"], c["out"], c["resolution"], c["formats"], c["atol"],
                               fluid_output=c.get("fluid_output", "composite"))
    for ch in checks:
        print(f"[fluidgan.export] {ch.format}: {ch.path}  max |exported - eager| = "
              f"{ch.max_abs_error:.3g} ({ch.evaluator})")
    return checks


def _main() -> None:
    @hydra.main(config_path="../conf", config_name="export", version_base="1.3")
    def run(cfg) -> None:
        configure_logs(cfg.get("verbose", False))
        with v.app_errors("fluidgan.export", CheckpointError, FileNotFoundError):
            main_from_config(cfg)

    run()


if __name__ == "__main__":
    _main()
