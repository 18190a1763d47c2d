# bench suite=train: the reference-style loop computes the Lightning modules' losses (same batch, same
# initial weights, two steps, fp32, within 1e-5), and the tiny CPU run writes a consistent table.
from __future__ import annotations

import copy
import csv
import json
from pathlib import Path

import lightning as L
import pytest
import torch
from hydra import compose, initialize_config_dir
from lightning_helpers import trainer

from fluidgan.benchmarks import train as bench

CONF = Path(__file__).resolve().parents[1] / "conf"


def suite_cfg(*overrides: str):
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return compose("bench", overrides=["suite=train", *overrides]).suite


class _Seed(L.Callback):
    """The same torch seed before each step as the reference loop gets (dropout masks)."""

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        torch.manual_seed(100 + batch_idx)


def lightning_losses(module, batch: dict, steps: int) -> list[dict[str, float]]:
    logged = []
    module.log_dict = lambda d, **kw: logged.append({k.removeprefix("train/"): float(v) for k, v in d.items()})
    loader = torch.utils.data.DataLoader(bench._SameBatch(batch, steps), batch_size=None)
    trainer(callbacks=[_Seed()]).fit(module, train_dataloaders=loader)
    return logged


def reference_losses(model: str, nets: dict, batch: dict, steps: int) -> list[dict[str, float]]:
    ref = bench.reference_model(model, nets, "cpu")
    out = []
    for i in range(steps):
        torch.manual_seed(100 + i)
        ref.train_step(batch)
        out.append({k: float(v) for k, v in ref.losses().items()})
    return out


# module's name -> the reference's terms (the reference halves each D loss; the module sums them)
PIX2PIX = {"loss_D": lambda r: r["D_real"] + r["D_fake"], "loss_G_gan": lambda r: r["G_GAN"],
           "loss_G_l1": lambda r: r["G_L1"]}
CYCLEGAN = {"loss_G_A": lambda r: r["G_A"], "loss_G_B": lambda r: r["G_B"],
            "loss_G_cycle_A": lambda r: r["cycle_A"], "loss_G_cycle_B": lambda r: r["cycle_B"],
            "loss_G_idt_A": lambda r: r["idt_A"], "loss_G_idt_B": lambda r: r["idt_B"],
            "loss_D_A": lambda r: 2 * r["D_A"], "loss_D_B": lambda r: 2 * r["D_B"]}


@pytest.mark.parametrize("model", ["pix2pix", "cyclegan"])
def test_reference_loop_computes_the_modules_losses(model):
    """Two steps from the same initial weights on the same batch: step 1 compares the loss
    definitions, step 2 the updates (Adam settings, which networks each step trains). The pools
    (50 images) are still filling after 2 x 2 images, so both return their input."""
    size = suite_cfg().sizes.cpu
    torch.manual_seed(0)
    module = bench.lightning_module(model, size, channels_last=False, fused_adam=True, compiled=False,
                                    finite_check_every=1)
    names = ("generator", "discriminator") if model == "pix2pix" else ("G_A", "G_B", "D_A", "D_B")
    keys = ("G", "D") if model == "pix2pix" else names
    nets = {k: copy.deepcopy(getattr(module, n)) for k, n in zip(keys, names)}
    batch = bench.synthetic_batch(2, int(size.resolutions[0]), seed=1)
    got = lightning_losses(module, batch, 2)
    ref = reference_losses(model, nets, batch, 2)
    mapping = PIX2PIX if model == "pix2pix" else CYCLEGAN
    assert len(got) == len(ref) == 2
    for step, (g, r) in enumerate(zip(got, ref)):
        assert set(g) == set(mapping), (step, sorted(g))
        for name, from_ref in mapping.items():
            assert g[name] == pytest.approx(from_ref(r), rel=1e-5, abs=1e-5), (step, name, g[name], from_ref(r))
    # the second step differs from the first: the weights were updated in both loops
    assert any(abs(got[1][n] - got[0][n]) > 1e-4 for n in mapping)


def test_tiny_cpu_run_writes_a_consistent_table(tmp_path):
    cfg = suite_cfg(f"suite.out={tmp_path}", "suite.config_budget_s=0.05", "suite.max_steps=2",
                    "suite.budget_s=300")
    out = bench.run(cfg)
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    fixed = [r for r in rows if r["role"] != "ablation"]
    steps = ["reference", "lightning fp32"] + [s for s, _ in bench.LADDER]
    assert [(r["model"], r["step"]) for r in fixed] == [(m, s) for m in cfg.models for s in steps] + [
        (m, f"+ batch {b}") for m in cfg.models for b in cfg.sizes.cpu.batches[m][0][1:]]
    refs = {r["model"]: float(r["images_per_s"]) for r in rows if r["loop"] == "reference"}
    for r in rows:
        assert r["status"] == "ok", r
        ips, b, n, sec = float(r["images_per_s"]), int(r["batch_size"]), int(r["steps"]), float(r["seconds"])
        assert ips > 0 and 1 <= n <= 2
        assert ips == pytest.approx(b * n / sec, rel=1e-3)  # recomputed from the row's own counts
        assert float(r["speedup_vs_reference"]) == pytest.approx(ips / refs[r["model"]], rel=1e-3)
    # settings: the batch-1 ladder is cumulative from fp32; the batch rows use every change; an
    # ablation row is the best batch without one change that lost more than 3 % at batch 1
    keys = ("precision", "channels_last", "fused_adam", "finite_check_every")
    as_csv = lambda d: {k: str(d[k]) for k in keys}  # noqa: E731
    for m in cfg.models:
        ladder = [r for r in rows if r["model"] == m and r["role"] in ("base", "change")]
        assert {k: ladder[0][k] for k in keys} == as_csv(bench.BASE)
        for prev, r, (_, change) in zip(ladder, ladder[1:], bench.LADDER):
            assert {k: r[k] for k in keys} == {**{k: prev[k] for k in keys}, **{k: str(v) for k, v in change.items()}}
            assert float(r["gain_vs_previous"]) == pytest.approx(
                float(r["images_per_s"]) / float(prev["images_per_s"]), rel=1e-3)
        sweep = [r for r in rows if r["model"] == m and r["role"] == "tuned"]
        assert all({k: r[k] for k in keys} == as_csv(bench.TUNED) for r in sweep)
        best = max([r for r in rows if r["model"] == m and r["role"] != "reference" and r["role"] != "ablation"],
                   key=lambda r: float(r["images_per_s"]))
        lost = [label.removeprefix("+ ") for prev, r, (label, _) in zip(ladder, ladder[1:], bench.LADDER)
                if float(r["images_per_s"]) < 0.97 * float(prev["images_per_s"])]
        ablations = [r for r in rows if r["model"] == m and r["role"] == "ablation"]
        expected = [] if best["batch_size"] == "1" else [f"batch {best['batch_size']} without {x}" for x in lost]
        assert [r["step"] for r in ablations] == expected
    info = json.loads((out / "results.json").read_text())["info"]
    assert info["torch"] == torch.__version__ and info["device"] == "cpu"
    text = (out / "README.md").read_text()
    assert "## cyclegan, 32x32" in text and "## pix2pix, 32x32" in text and "x reference" in text
    assert text.count("| ok |") == len(rows)


def test_budget_skips_rows_instead_of_overrunning(tmp_path):
    cfg = suite_cfg("suite.budget_s=0")
    rows = bench.run_plan(cfg, torch.device("cpu"), "cpu")
    assert rows and all(r["status"] == "skipped (budget)" for r in rows)
    text = bench.readme(rows, bench.machine_info(torch.device("cpu")), cfg)
    assert text.count("skipped (budget)") == len(rows)


def test_refuses_to_write_over_another_study(tmp_path):
    (tmp_path / "networks.csv").write_text("x\n")
    with pytest.raises(FileExistsError, match="suite.out"):
        bench.run(suite_cfg(f"suite.out={tmp_path}", "suite.budget_s=0"))


def test_cuda_plan_drops_a_step_that_does_not_pay_and_compiles_at_the_best_batch(monkeypatch):
    """The full-size plan with a fake measurement (no GPU): channels_last loses for CycleGAN at
    batch 1 and at its best batch, so the 256 and compile rows leave it out; Pix2Pix keeps it."""
    def fake(row, cfg, size, device, timing):
        rate = 10.0 * row["batch_size"] * (1.1 if row["precision"] == "bf16-mixed" else 1.0)
        if row["model"] == "cyclegan" and row["channels_last"]:
            rate *= 0.8
        rate *= 1.2 if row["compiled"] else 1.0
        row.update(status="ok", steps=1, seconds=row["batch_size"] / rate, images_per_s=rate)

    monkeypatch.setattr(bench, "_measure", fake)
    cfg = suite_cfg("suite.device=cuda:0", "suite.budget_s=1e6")
    rows = bench.run_plan(cfg, torch.device("cpu"), "cuda")
    by = {(r["model"], r["resolution"], r["step"]): r for r in rows}
    cyc_best = max(cfg.sizes.cuda.batches.cyclegan[0])
    ablation = by[("cyclegan", 512, f"batch {cyc_best} without channels_last")]
    assert ablation["batch_size"] == cyc_best and not ablation["channels_last"]
    assert not any(r["role"] == "ablation" for r in rows if r["model"] == "pix2pix")
    for model, channels_last in (("cyclegan", False), ("pix2pix", True)):
        later = [r for r in rows if r["model"] == model and (r["resolution"] == 256 or r["role"] == "compile")
                 and r["role"] != "reference"]
        assert later and all(r["channels_last"] is channels_last and r["precision"] == "bf16-mixed"
                             for r in later), model
        compiled = by[(model, 512, "+ torch.compile (generators)")]
        assert compiled["compiled"] and compiled["batch_size"] == max(cfg.sizes.cuda.batches[model][0])
        assert compiled["gain_vs_previous"] == pytest.approx(1.2)
