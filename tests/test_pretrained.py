# Shipped weights (fluidgan.pretrained): fp16 export and load round trip, manifest against hashlib,
# refusal of wrong names, damaged and oversized files, the listing CLI, from_pretrained, compare/export
# with "pretrained:<name>", the check figure against a float64 recomputation; and the shipped weights.
import copy
import hashlib
import json
import math
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
from test_compare_fixtures import make_tiny_checkpoint

from fluidgan.pretrained import (
    MANIFEST_KEYS,
    PACKAGE_WEIGHTS_DIR,
    DamagedWeightsError,
    UnknownWeightsError,
    WeightsTooLargeError,
    available,
    check_frame_psnr,
    export_pretrained,
    load_pretrained,
    resolve_generator,
)

SCENE = {"_target_": "test_data_fakes.FakeScene", "num_particles": 100, "num_frames": 2}
CHECK = {"scene": SCENE, "testset": "zoom", "num_frames": 2, "frame": 1, "resolution": 32,
         "renderers": {"_target_": "test_data_fakes.FakeRenderers"}}
WEIGHTS = {"p2p_normals": ("pix2pix", "normals", 0), "cg_raytrace": ("cyclegan", "raytrace", 1)}
U16 = 2.0 ** -11     # unit roundoff of fp16, round to nearest: fl(w) = w (1 + e), |e| <= 2^-11
SUB16 = 2.0 ** -25   # half the fp16 subnormal spacing: the absolute error bound below 2^-14


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    """Two tiny checkpoints exported as weights under a tmp root: {name: (ckpt path, module)}."""
    tmp = tmp_path_factory.mktemp("pretrained")
    out = {}
    for name, (kind, target, seed) in WEIGHTS.items():
        module = make_tiny_checkpoint(tmp / f"{name}.ckpt", kind, target, seed=seed)
        export_pretrained(tmp / f"{name}.ckpt", name, out_root=tmp / "weights",
                          metrics={"zoom": {"psnr": 20.0 + seed}}, check=CHECK)
        out[name] = (tmp / f"{name}.ckpt", module)
    return tmp / "weights", out


def _a_to_b(module):
    return module.generator if hasattr(module, "generator") else module.G_A


def _rounded(net):
    """Copy of `net` with every floating tensor rounded to fp16 and widened back (the reference)."""
    net = copy.deepcopy(net).eval()
    with torch.no_grad():
        for v in net.state_dict().values():
            if v.is_floating_point():
                v.copy_(v.half().float())
    return net


def fp16_bound(net, fn, draws=8, margin=2.0, seed=0):
    """Bound on |fn(fp16-rounded net) - fn(net)|_inf from fp16's rounding model alone: `margin` x the
    largest change over `draws` perturbations of every floating tensor by a uniform error within
    max(2^-11 |w|, 2^-25) (no fp16 arithmetic; round to nearest errs less than uniform on average)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        ref = fn(net)
        worst = 0.0
        for _ in range(draws):
            pert = copy.deepcopy(net)
            for v in pert.state_dict().values():
                if v.is_floating_point():
                    err = torch.maximum(U16 * v.abs(), torch.full_like(v, SUB16))
                    v.add_((torch.rand(v.shape, generator=g) * 2 - 1) * err)
            worst = max(worst, (fn(pert) - ref).abs().max().item())
    return margin * worst


def test_fp16_state_dict_round_trips_exactly(shipped):
    root, nets = shipped
    for name, (_, module) in nets.items():
        ref = _a_to_b(module).state_dict()
        stored = torch.load(root / name / "generator.pt", weights_only=True)
        assert stored.keys() == ref.keys()
        loaded = load_pretrained(name, root=root)
        got = loaded.generator.state_dict()
        changed = 0
        for k, v in ref.items():
            if v.is_floating_point():
                assert stored[k].dtype == torch.float16 and got[k].dtype == torch.float32, k
                assert torch.equal(got[k], v.half().float()), k   # exact: fp16 -> fp32 is exact
                changed += int(not torch.equal(got[k], v))
            else:
                assert torch.equal(got[k], v), k                   # num_batches_tracked
        assert changed > 0, "no tensor was changed by fp16 rounding: the test would prove nothing"
        assert loaded.path == f"pretrained:{name}" and not loaded.generator.training
        assert (loaded.model, loaded.target) == WEIGHTS[name][:2]
        assert loaded.discard_probability == 0.4  # from the training config, through the manifest


def test_outputs_within_the_fp16_rounding_bound(shipped):
    root, nets = shipped
    x = torch.rand(2, 3, 32, 32, generator=torch.Generator().manual_seed(3)) * 2 - 1
    for name, (_, module) in nets.items():
        net = _a_to_b(module).eval()
        bound = fp16_bound(net, lambda n: n(x))
        with torch.no_grad():
            diff = (load_pretrained(name, root=root).generator(x) - net(x)).abs().max().item()
            exact = (load_pretrained(name, root=root).generator(x) - _rounded(net)(x)).abs().max().item()
        assert 0 < diff <= bound < 1e-2, (name, diff, bound)
        assert exact == 0.0  # the same fp32 weights and kernels as the rounded reference


def test_manifest_records_the_file_and_the_run(shipped):
    root, nets = shipped
    for name, (ckpt, module) in nets.items():
        f = root / name / "generator.pt"
        m = json.loads((root / name / "manifest.json").read_text())
        assert list(m) == list(MANIFEST_KEYS)
        assert m["sha256"] == hashlib.sha256(f.read_bytes()).hexdigest()
        assert m["size_bytes"] == os.path.getsize(f)
        assert m["parameters"] == sum(p.numel() for p in _a_to_b(module).parameters())
        stored = torch.load(ckpt, weights_only=False)["fluidgan_config"]
        assert m["config"] == stored and m["source_checkpoint"] == str(ckpt)
        assert m["generator"] == stored["model"]["generator"]
        assert (m["model"], m["target"], m["in_channels"], m["out_channels"]) == (*WEIGHTS[name][:2], 3, 3)
        assert m["impostor"] == {"discard_probability": 0.4, "impostor_hash": "pcg", "iso_level": 0.5}
        assert m["metrics"] == {"zoom": {"psnr": 20.0 + WEIGHTS[name][2]}}
        assert re.fullmatch(r"[0-9a-f]{40}(\+dirty)?|unknown", m["git_revision"])
        assert m["check"]["settings"]["frame"] == 1 and math.isfinite(m["check"]["psnr"])
        assert available(root)[name] == m
    assert not list(root.rglob(".*tmp")), "temporary files left behind"


def test_check_figure_matches_float64_recomputation(shipped):
    """check_frame_psnr of the loaded weights reproduces the manifest's figure, and both equal a
    float64 numpy PSNR of the fp16-rounded module on the same held-out frame."""
    from test_data_fakes import FakeRenderers

    from fluidgan.data.testsets import make_testset
    from fluidgan.render.camera import Camera
    from fluidgan.render.environment import Environment
    from fluidgan.render.shading import shade

    root, nets = shipped
    for name, (_, module) in nets.items():
        m = available(root)[name]
        assert check_frame_psnr(load_pretrained(name, root=root), m["check"]["settings"]) == \
            pytest.approx(m["check"]["psnr"], abs=1e-9)
        target = WEIGHTS[name][1]
        pair = make_testset("zoom", SCENE, 2, 32, {"kind": target}, 0, {"discard_probability": 0.4},
                            FakeRenderers(), "cpu")[1]
        x = torch.from_numpy(pair.input).permute(2, 0, 1)[None] * 2 - 1
        with torch.no_grad():
            y = (_rounded(_a_to_b(module))(x).clamp(-1, 1) + 1) / 2
        t = torch.from_numpy(pair.target).permute(2, 0, 1)[None]
        if target == "normals":
            cam, env = Camera.from_dict(pair.meta["camera"]), Environment.default()
            y = shade(y, None, cam, environment=env).clamp(0, 1)
            t = shade(t, torch.from_numpy(pair.mask)[None, None], cam, environment=env).clamp(0, 1)
        mse = np.mean((y.numpy().astype(np.float64) - t.numpy().astype(np.float64)) ** 2)
        assert m["check"]["psnr"] == pytest.approx(10 * math.log10(1.0 / mse), abs=1e-4), name


def test_wrong_name_lists_the_available_ones(shipped, monkeypatch):
    root, _ = shipped
    with pytest.raises(UnknownWeightsError, match="'t9'.*available: cg_raytrace, p2p_normals") as e:
        load_pretrained("t9", root=root)
    assert isinstance(e.value, KeyError) and isinstance(e.value, ValueError)
    monkeypatch.setenv("FLUIDGAN_WEIGHTS_DIR", str(root))
    with pytest.raises(KeyError, match="available: cg_raytrace, p2p_normals"):
        resolve_generator("pretrained:../p2p_normals")
    assert resolve_generator("pretrained:p2p_normals").path == "pretrained:p2p_normals"


def test_one_flipped_byte_is_refused(shipped, tmp_path):
    root, _ = shipped
    shutil.copytree(root / "p2p_normals", tmp_path / "p2p_normals")
    f = tmp_path / "p2p_normals" / "generator.pt"
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0x01
    f.write_bytes(bytes(data))
    good = json.loads((root / "p2p_normals" / "manifest.json").read_text())["sha256"]
    bad = hashlib.sha256(bytes(data)).hexdigest()
    with pytest.raises(DamagedWeightsError, match=re.escape(f"{f} is damaged: sha256 {bad}, "
                                                            f"manifest records {good}")):
        load_pretrained("p2p_normals", root=tmp_path)


def test_oversized_weights_are_refused(shipped, tmp_path):
    _, nets = shipped
    ckpt = nets["p2p_normals"][0]
    with pytest.raises(WeightsTooLargeError, match=r"would be [\d,]+ bytes .* over the limit of 1,000 bytes"):
        export_pretrained(ckpt, "big", out_root=tmp_path, max_bytes=1000)
    assert not (tmp_path / "big").exists()
    size = export_pretrained(ckpt, "a", out_root=tmp_path).joinpath("generator.pt").stat().st_size
    with pytest.raises(WeightsTooLargeError, match=f"to {2 * size:,} bytes, over the total limit"):
        export_pretrained(ckpt, "b", out_root=tmp_path, max_total_bytes=2 * size - 1)
    assert sorted(available(tmp_path)) == ["a"]
    with pytest.raises(ValueError, match="weights name must match"):
        export_pretrained(ckpt, "../escape", out_root=tmp_path)


def test_listing_cli(shipped):
    root, nets = shipped
    env = {**os.environ, "FLUIDGAN_WEIGHTS_DIR": str(root)}
    run = lambda *a: subprocess.run([sys.executable, "-m", "fluidgan.pretrained", *a], env=env,  # noqa: E731
                                    capture_output=True, text=True, timeout=300)
    table = run()
    assert table.returncode == 0, table.stderr
    rows = [line for line in table.stdout.splitlines() if line.startswith("| ") and "name" not in line]
    assert len(rows) == 2
    for name, (_, module) in nets.items():
        row = next(r for r in rows if r.startswith(f"| {name} |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        size = (root / name / "generator.pt").stat().st_size
        params = sum(p.numel() for p in _a_to_b(module).parameters())
        assert cells == [name, *WEIGHTS[name][:2], "-", f"{params:,}", f"{size / 1e6:.2f}",
                         f"zoom.psnr={20.0 + WEIGHTS[name][2]:.4g}"]
    one = run("cg_raytrace")
    assert one.returncode == 0 and json.loads(one.stdout) == \
        json.loads((root / "cg_raytrace" / "manifest.json").read_text())
    bad = run("t9")
    assert bad.returncode == 2 and "available: cg_raytrace, p2p_normals" in bad.stderr


def test_from_pretrained_renders_like_from_checkpoint(shipped):
    from fluidgan.realtime import RealtimeRenderer, from_network, to_network
    from fluidgan.render import Camera

    root, nets = shipped
    ckpt, module = nets["cg_raytrace"]
    rng = np.random.default_rng(0)
    pos = rng.uniform((0.2, 0.0, 0.2), (0.8, 0.5, 0.8), (400, 3)).astype(np.float32)
    cam = Camera.look_at((1.8, 1.0, 1.8), (0.5, 0.25, 0.5), width=32, height=32, near=0.05, far=5.0)
    kw = dict(device="cpu", precision="fp32", channels_last=False, support_radius=0.08, seed=5)
    rp = RealtimeRenderer.from_pretrained("cg_raytrace", root=root, **kw)
    rc = RealtimeRenderer.from_checkpoint(ckpt, **kw)
    assert rp.info.checkpoint == "pretrained:cg_raytrace" and rp.info.model == "cyclegan"
    assert (rp.target, rp.discard_probability) == ("raytrace", 0.4)
    got, ref = rp.render(pos, cam), rc.render(pos, cam)
    enc, _ = rc.impostor(pos, cam)
    bound = fp16_bound(_a_to_b(module).eval(), lambda n: from_network(n(to_network(enc))))
    diff = (got - ref).abs().max().item()
    assert 0 < diff <= bound < 1e-2, (diff, bound)
    assert ref.std() > 1e-3


def test_compare_and_export_accept_pretrained_names(shipped, tmp_path, monkeypatch):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf
    from test_data_fakes import FakeRenderers

    from fluidgan.compare import main_from_config
    from fluidgan.data.testsets import make_testset
    from fluidgan.export import export_checkpoint

    root, nets = shipped
    ckpt, module = nets["p2p_normals"]
    monkeypatch.setenv("FLUIDGAN_WEIGHTS_DIR", str(root))
    conf = str(__import__("pathlib").Path(__file__).resolve().parents[1] / "conf")
    with initialize_config_dir(config_dir=conf, version_base="1.3"):
        cfg = compose("compare", overrides=[f"ckpts=[pretrained:p2p_normals,{ckpt}]", "testsets=[zoom]",
                                            "num_frames=2", "resolution=32", "latency_repeats=1",
                                            "flip=false", "include_reference=false",
                                            f"out={tmp_path / 'out'}", f"cache_dir={tmp_path / 'cache'}",
                                            "+renderers._target_=test_data_fakes.FakeRenderers"])
    cfg.scene = OmegaConf.create(SCENE)
    doc = main_from_config(cfg)
    assert doc["checkpoints"]["ckpt0_pix2pix_normals"]["path"] == "pretrained:p2p_normals"
    assert doc["checkpoints"]["ckpt1_pix2pix_normals"]["path"] == str(ckpt)
    pairs = make_testset("zoom", SCENE, 2, 32, {"kind": "normals"}, 0, {"discard_probability": 0.4},
                         FakeRenderers(), "cpu", tmp_path / "cache")
    x = torch.from_numpy(np.stack([p.input for p in pairs])).permute(0, 3, 1, 2) * 2 - 1
    with torch.no_grad():
        y = ((_rounded(_a_to_b(module))(x) + 1) / 2).permute(0, 2, 3, 1).numpy().astype(np.float64)
    psnr = [10 * math.log10(1.0 / np.mean((a - p.target) ** 2)) for a, p in zip(y, pairs)]
    row = next(r for r in doc["rows"] if r["space"] == "normals" and r["method"] == "ckpt0_pix2pix_normals")
    assert row["psnr"] == pytest.approx(np.mean(psnr), abs=1e-4)

    checks = export_checkpoint("pretrained:p2p_normals", tmp_path / "export", resolution=32,
                               formats=("torchscript",))
    assert checks[0].max_abs_error <= 1e-4
    meta = json.loads((tmp_path / "export" / "generator.export.json").read_text())
    assert meta["checkpoint"] == "pretrained:p2p_normals" and meta["model"] == "pix2pix"


SHIPPED = sorted(available(PACKAGE_WEIGHTS_DIR))


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_weights_reproduce_their_check(name):
    """Every weight under fluidgan/weights loads (sha256 checked), fits the size limits and
    reproduces its manifest's check PSNR within 0.5 dB on a frame rendered here on CPU (issue 15
    sec. 6). Collected with no cases (skipped) until weights are shipped."""
    m = available(PACKAGE_WEIGHTS_DIR)[name]
    sizes = [(PACKAGE_WEIGHTS_DIR / n / "generator.pt").stat().st_size for n in SHIPPED]
    assert (PACKAGE_WEIGHTS_DIR / name / "generator.pt").stat().st_size <= 8_000_000
    assert sum(sizes) <= 24_000_000
    assert m["check"] is not None, f"{name}: the manifest has no check figure"
    loaded = load_pretrained(name, root=PACKAGE_WEIGHTS_DIR)
    assert check_frame_psnr(loaded, m["check"]["settings"]) == pytest.approx(m["check"]["psnr"], abs=0.5)
