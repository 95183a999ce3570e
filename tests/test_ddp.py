"""Data-parallel training (l2g/distributed.py): a real `l2g-exp train --nproc 2` (torchrun,
gloo on the CPU) of a tiny run against the one-process run of the same global batch, the
batch split, and the training pass's bf16 autocast (CUDA only)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

import l2g.training.checkpoints as CK
import l2g.training.train as T
from l2g.data.dataset import DataSet
from l2g.data.objects.urdf import write_object_urdf
from l2g.device import bf16_forward
from l2g.distributed import Ranks, local_part
from l2g.grasp import contacts_to_pose
from l2g.io import write_npz
from l2g.params import load_config
from l2g.tracking.tracker import Tracker
from tests.conftest import ROOT, tool_env
from tests.test_train import tiny_data  # noqa: F401 (fixture)

STEPS = 20
TINY = {  # tests/test_train.py's tiny networks, 20 steps of a global batch of 4
    "profile": "ddp-test",
    "paths": {"data": "data/profiles/ddp-test", "reports": "reports/profiles/ddp-test"},
    "model": {
        "points": 256,
        "encoder": {"npoint_factor": 0.125, "width_factor": 0.25},
        "l2g": {"m": 16, "nn": 8},
        "gpnet": {"region_width": 8, "train_proposals": 40, "grasp_samples": 16},
    },
    "train": {
        "steps": STEPS,
        "batch_size": 4,
        "lr_halve_every": 10,
        "t_lr": 0.05,
        "checkpoint_every": 20,
        "log_every": 1,
        "classifier_grasps": 32,
        "predicted_share": 0.3,  # the reweighted predicted-grasp BCE: a batch-wide share
        "device": "cpu",
    },
    "studies": {"steps": 10},  # at most train.steps
    "evaluate": {"views_per_object": 1, "sim_per_view": 8, "calibrate": False},  # plateau
}


def _with_urdfs(data: Path) -> Path:
    """tests/test_train.py's tiny data with what the plateau check that `l2g-exp train` runs
    on the validation objects reads besides: each box's URDF and its grasps' poses."""
    ds = DataSet(data / "synthetic")
    for obj in ds.read_manifest()["objects"]:
        urdf, mesh = ds.urdf(obj["id"]), ds.mesh(obj["id"])
        urdf.parent.mkdir(parents=True, exist_ok=True)
        relative = os.path.relpath(mesh, urdf.parent)
        write_object_urdf(urdf, obj["id"], relative, relative, 0.1, (0.0, 0.0, 0.05))
        poses = ("centres", "quats_wxyz", "widths")  # made here: a second call remakes them
        grasps = {k: v for k, v in np.load(ds.grasps(obj["id"])).items() if k not in poses}
        centres, quats, widths = contacts_to_pose(grasps["contacts"], grasps["cos"])
        write_npz(ds.grasps(obj["id"]), **grasps, centres=centres, quats_wxyz=quats, widths=widths)
    return data


def _train_two(model: str, data: Path, profile: Path) -> str:
    """`l2g-exp train MODEL --nproc 2` in data's parent folder; its stdout."""
    cmd = [sys.executable, "-m", "l2g.cli", "train", model, "--seed", "0", "--nproc", "2"]
    cmd += ["--params", str(ROOT / "params.yaml"), "--profile", str(profile)]
    cmd += ["--data-root", str(data), "--reports-root", str(data.parent / "reports")]
    env = {k: v for k, v in tool_env().items() if k != "WORLD_SIZE"}
    env["PYTHONPATH"] = str(ROOT)
    proc = subprocess.run(cmd, cwd=data.parent, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return proc.stdout


@pytest.mark.parametrize("model", ["l2g", "gpnet"])
def test_two_processes_train_as_one(model: str, tiny_data: Path, tmp_path: Path):  # noqa: F811
    profile = tmp_path / "ddp.yaml"
    profile.write_text(yaml.safe_dump(TINY))
    cfg = load_config(ROOT / "params.yaml", str(profile))
    # both runs with the URDFs: the training diagnostics simulate the validation grasps
    one = T.train(cfg, model, 0, _with_urdfs(tiny_data), tmp_path / "one", progress=False)
    two_data = tmp_path / "two" / "data"
    shutil.copytree(_with_urdfs(tiny_data), two_data)  # its own checkpoints and view cache
    printed = _train_two(model, two_data, profile)

    run = two_data / "runs" / f"{model}-0"
    two = CK.load_checkpoint(run / "checkpoint.pt", model)["history"]
    assert [r["step"] for r in two] == list(range(1, STEPS + 1))
    for a, b in zip(one.history, two, strict=True):
        assert a.keys() == b.keys()
        assert b["loss"] == pytest.approx(a["loss"], rel=1e-4)
        # step 1 (the same weights, the batch split over two ranks) checks the weighting of
        # each term and statistic; later steps drift by Adam's amplification of float rounding
        rel = 1e-5 if b["step"] == 1 else 1e-3
        assert [b[k] for k in a] == pytest.approx([a[k] for k in a], rel=rel, nan_ok=True)

    # rank 0 alone reports and tracks: one printed summary, one report, one MLflow run, and
    # the checkpoint's side file names that run (the other rank has none)
    assert len(printed.strip().splitlines()) == 1 and json.loads(printed)["steps"] == STEPS
    report = json.loads((tmp_path / "two" / "reports" / "train" / f"{model}-0.json").read_text())
    assert report["processes"] == 2 and "processes" not in one.report
    assert report["plateau"]["points"]  # rank 0 ran the check at the checkpoints
    tracker = Tracker(root=tmp_path / "two")
    runs = tracker.client.search_runs([tracker.experiment_id("main")])
    assert [r.info.run_id for r in runs] == [report["mlflow_run_id"]]
    side = json.loads(run.with_name(f"{model}-0.run.json").read_text())
    assert side["mlflow_run_id"] == report["mlflow_run_id"] and side["step"] == STEPS


def test_the_global_batch_splits_evenly_or_not_at_all():
    assert [local_part(6, Ranks(r, 3)) for r in range(3)] == [
        slice(0, 2),
        slice(2, 4),
        slice(4, 6),
    ]
    assert local_part(6, Ranks()) == slice(0, 6)
    with pytest.raises(ValueError, match="multiple of 4"):
        local_part(6, Ranks(0, 4))


def test_train_refuses_a_batch_that_does_not_split(tmp_path: Path):
    profile = tmp_path / "odd.yaml"
    profile.write_text(yaml.safe_dump({**TINY, "train": {**TINY["train"], "batch_size": 3}}))
    cmd = [sys.executable, "-m", "l2g.cli", "train", "l2g", "--nproc", "2"]
    cmd += ["--params", str(ROOT / "params.yaml"), "--profile", str(profile)]
    cmd += ["--data-root", str(tmp_path / "none")]
    proc = subprocess.run(cmd, cwd=tmp_path, env=tool_env(), capture_output=True, text=True)
    assert proc.returncode != 0 and "does not split over --nproc 2" in proc.stderr


def _pass(x: torch.Tensor) -> dict[str, torch.Tensor]:
    """A stand-in training pass: a matrix product, and whether CUDA autocast was on."""
    return {"y": x @ x, "autocast": torch.tensor(torch.is_autocast_enabled("cuda"))}


def test_bf16_autocast_is_off_on_the_cpu():
    assert bf16_forward(_pass, torch.device("cpu")) is _pass  # the CPU runs its exact pass


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_bf16_autocast_on_cuda_returns_float32():
    out = bf16_forward(_pass, torch.device("cuda"))(torch.randn(8, 8, device="cuda"))
    assert out["autocast"].item() and out["y"].dtype == torch.float32
