"""The benchmark commands print the figures their targets are checked by."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import torch
from typer.testing import CliRunner

from l2g.bench import bench_sim
from l2g.cli import app
from l2g.params import load_config
from l2g.training.build import build_model
from l2g.training.checkpoints import CHECKPOINT_FORMAT, CHECKPOINT_VERSION, save_checkpoint

PARAMS = str(Path(__file__).resolve().parents[1] / "params.yaml")

SIM_KEYS = {
    "trials_per_s_per_core": float,
    "trials_per_s_all_workers": float,
    "workers": int,
    "ms_per_full_trial": float,
    "ms_per_start_collision": float,
    "agreement_fast_vs_faithful": float,
    "agreement_reaching_close": float,
}


def test_bench_sim_reports_every_figure():
    result = bench_sim(workers=1, candidates=45, sample_size=30, categories=("cuboid", "mug"))
    for key, kind in SIM_KEYS.items():
        assert isinstance(result[key], kind), key
    assert result["trials"] >= 90
    assert 0.0 <= result["agreement_fast_vs_faithful"] <= 1.0
    assert result["trials_per_s_per_core"] > 0


def test_bench_render_json():
    out = CliRunner().invoke(
        app, ["bench", "render", "--json", "--views", "2", "--width", "160", "--height", "120"]
    )
    assert out.exit_code == 0, out.output
    result = json.loads(out.stdout)
    assert isinstance(result["ms_per_view"], float) and result["ms_per_view"] > 0
    assert result["views"] == 16


def _checkpoint(path: Path, model: str) -> None:
    """A checkpoint of the smoke profile's `model`, as the train stage writes one."""
    cfg = load_config(PARAMS, "smoke")
    torch.manual_seed(1)
    save_checkpoint(
        path,
        {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "model": model,
            "model_config": json.loads(json.dumps(dataclasses.asdict(cfg.model))),
            "state_dict": build_model(model, cfg.model).state_dict(),
            "step": 12,
        },
    )


def test_bench_infer_times_the_runs_checkpoint_and_says_fresh_weights(tmp_path: Path):
    run = tmp_path / "runs" / "l2g-0" / "checkpoint.pt"
    _checkpoint(run, "l2g")
    args = ["bench", "infer", "--views", "1", "--params", PARAMS, "--profile", "smoke"]
    args += ["--data-root", str(tmp_path)]
    out = CliRunner().invoke(
        app, [*args, "--model", "l2g", "--model", "gpnet", "--fresh-proposal-cap", "50", "--json"]
    )
    assert out.exit_code == 0, out.output
    result = json.loads(out.stdout)
    assert result["l2g"]["weights"] == str(run)  # data/runs/l2g-0/, as evaluate reads it
    assert "proposal_cap" not in result["l2g"]
    gpnet = result["gpnet"]  # no gpnet-0 run: fresh weights, capped
    assert gpnet["weights"] == "fresh" and gpnet["proposal_cap"] == 50
    assert 0 < gpnet["scored_mean"] <= 50 < gpnet["proposals_mean"]
    for timing in result.values():
        assert timing["clouds"] == 8 and timing["points"] == 512 and timing["min_ms"] > 0
    # on stderr: how each model is timed, then progress per model and cloud
    assert f"l2g: {run}\n" in out.stderr
    assert "gpnet: fresh weights, untrained; at most 50 proposals a cloud\n" in out.stderr
    assert "bench clouds" in out.stderr and "gpnet (fresh weights)" in out.stderr
    assert "8/8" in out.stderr and f"{3 + 8}/{3 + 8}" in out.stderr  # clouds; warm-up + timed

    out = CliRunner().invoke(app, [*args, "--model", "gpnet", "--fresh-proposal-cap", "20"])
    assert out.exit_code == 0, out.output
    lines = out.stdout.splitlines()
    assert lines[0].startswith("gpnet (fresh weights, untrained; at most 20 proposals a cloud, ")
    assert lines[-1].startswith("fresh weights: gpnet (no ") and "l2g-exp train" in lines[-1]


def test_bench_step_splits_each_models_step_and_names_its_top_operators(smoke_repo: Path):
    from tests.conftest import SMOKE_DATA

    out = CliRunner().invoke(
        app,
        ["bench", "step", "--params", str(smoke_repo / "params.yaml"), "--profile", "smoke",
         "--data-root", str(smoke_repo / SMOKE_DATA), "--model", "l2g", "--model", "gpnet_deco",
         "--steps", "2", "--warmup", "1", "--top", "5", "--json"],
    )  # fmt: skip
    assert out.exit_code == 0, out.output
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert set(result) == {"l2g", "gpnet_deco"}
    for name, r in result.items():
        assert set(r["phases_ms"]) == {"batch", "forward", "backward", "optimiser"}
        assert r["step_ms"] == sum(r["phases_ms"].values()) and r["step_ms"] > 0
        assert 0 < sum(r["forward_parts_ms"].values()) <= r["phases_ms"]["forward"] + 1e-6
        assert len(r["top_ops"]) == 5 and all(0 < op["self_share"] <= 1 for op in r["top_ops"])
        assert r["batch_size"] == 2 and r["points"] == 512, name  # the smoke profile's
    assert "encoder" in result["l2g"]["forward_parts_ms"]
    assert result["gpnet_deco"]["weights"].endswith("deco.pt")  # the pretrain stage's
    assert "encoder" not in result["gpnet_deco"]["forward_parts_ms"]  # frozen: precomputed
