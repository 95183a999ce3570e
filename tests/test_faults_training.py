"""Training's faults, each in the class it must fall in: a diverged run stops with one line
naming the step and the loss (nothing of it saved); a checkpoint of NaN weights or of a cloud
size no machine holds is refused by everything that loads one; a run resumed after a kill
writes the very bytes of an uninterrupted one (on the tiny data of test_train)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import torch

import l2g.training.checkpoints as CK
import l2g.training.train as T
from l2g.config import ConfigError
from l2g.training.build import build_model
from tests.test_train import TINY_MODEL, tiny_config
from tests.test_train import tiny_data as tiny_data  # the fixture


def test_a_diverged_training_stops_naming_the_step_and_the_loss(tiny_data: Path, tmp_path):
    """train.lr 1e30: the first step's update leaves weights near 1e30, the second's loss is
    no longer finite; the run stops there (a settings error, one line), before the step-2
    checkpoint is written."""
    with pytest.raises(CK.DivergedError) as caught:
        T.train(tiny_config(lr=1e30), "l2g", 0, tiny_data, tmp_path / "run", progress=False)
    message = str(caught.value)
    assert isinstance(caught.value, ConfigError) and "\n" not in message
    assert (
        message.startswith("train l2g-0: diverged at step ") and "lower train.lr (1e+30)" in message
    )
    step = int(message.split("step ")[1].split(" ")[0])
    assert 1 <= step <= 2 and (
        "loss nan" in message or "loss inf" in message or "weight" in message
    )
    assert not (tmp_path / "run" / "checkpoint.pt").exists()


def _checkpoint(path: Path, points: int = 256, nan: bool = False) -> Path:
    """A checkpoint of the tiny L2G network as training writes one (fresh weights)."""
    import dataclasses
    import json

    model = dataclasses.replace(TINY_MODEL, points=points)
    torch.manual_seed(0)
    state = build_model("l2g", TINY_MODEL).state_dict()
    if nan:
        next(v for v in state.values() if v.is_floating_point()).fill_(float("nan"))
    payload = {"format": CK.CHECKPOINT_FORMAT, "version": CK.CHECKPOINT_VERSION, "model": "l2g",
               "model_config": json.loads(json.dumps(dataclasses.asdict(model))),
               "step": 2, "state_dict": state}  # fmt: skip
    CK.save_checkpoint(path, payload)
    return path


def test_nan_weights_are_refused_by_everything_that_loads_a_checkpoint(tmp_path):
    """validate, evaluate and predict rebuild the network with model_from_checkpoint; a
    resumed run loads with load_checkpoint: each refuses it (CheckpointError, one line)."""
    from l2g.evaluation.planner import load_predictor

    good, bad = _checkpoint(tmp_path / "good.pt"), _checkpoint(tmp_path / "nan.pt", nan=True)
    assert CK.model_from_checkpoint(good)[2]["step"] == 2
    for load in (CK.load_checkpoint, CK.model_from_checkpoint, lambda p: load_predictor(str(p))):
        with pytest.raises(CK.CheckpointError, match=r"nan.pt: its weights are not finite"):
            load(bad)


def test_a_checkpoint_whose_cloud_cannot_fit_is_refused(tmp_path, monkeypatch):
    import l2g.params as P

    monkeypatch.setattr(P, "machine_memory", lambda: 64 * 2**30)
    huge = _checkpoint(tmp_path / "huge.pt", points=10**9)
    with pytest.raises(CK.CheckpointError, match=r"huge.pt.*model.points \(1,000,000,000\) needs"):
        CK.model_from_checkpoint(huge)


def test_a_run_resumed_after_a_kill_writes_the_uninterrupted_runs_bytes(
    tiny_data: Path, tmp_path, monkeypatch
):
    """Stopped right after its step-2 checkpoint (as kill -9 would leave it) and run again:
    the final checkpoint is byte for byte the one of a run never stopped (the history it
    loaded and the rows it made pickle alike: l2g.io's pickle has no memo)."""
    cfg = tiny_config(steps=4, checkpoint_every=2, log_every=1)
    whole = T.train(cfg, "l2g", 0, tiny_data, tmp_path / "whole", progress=False)
    save = T.save_checkpoint

    def save_then_die(path, payload):
        save(path, payload)
        if payload["step"] == 2:
            raise SystemExit(137)  # nothing after the checkpoint runs

    monkeypatch.setattr(T, "save_checkpoint", save_then_die)
    with pytest.raises(SystemExit):
        T.train(cfg, "l2g", 0, tiny_data, tmp_path / "resumed", progress=False)
    monkeypatch.setattr(T, "save_checkpoint", save)
    resumed = T.train(cfg, "l2g", 0, tiny_data, tmp_path / "resumed", progress=False)
    assert resumed.history[0]["step"] == 1 and len(resumed.history) == 4
    assert resumed.checkpoint.read_bytes() == whole.checkpoint.read_bytes()


def _views(n: int = 3) -> list:
    """Stand-ins for training views: what the cache reads of one (object, view, cloud)."""
    from types import SimpleNamespace

    rng = np.random.default_rng(0)
    return [
        SimpleNamespace(obj_id=f"box-{i}", view=0, cloud=rng.random((64, 3)).astype(np.float32))
        for i in range(n)
    ]


def _indices(views: list) -> None:
    """A computation whose right answer is known: the view's point order, as int64 indices."""
    for v in views:
        v.indices = torch.from_numpy(np.argsort(v.cloud[:, 0], kind="stable")).to(torch.int64)


def test_a_cache_file_with_flipped_bytes_is_recomputed_not_trained_on(tmp_path):
    from l2g.training.precompute import cached

    folder = tmp_path / "cache"
    assert cached(_views(), "indices", folder, {"s": 1}, _indices) == 3
    (path,) = folder.glob("indices-*.pt")
    assert cached(_views(), "indices", folder, {"s": 1}, _indices) == 0  # all read back
    want = _views()
    _indices(want)
    data = bytearray(path.read_bytes())
    stored = want[1].indices.numpy().tobytes()
    at = data.index(stored) + len(stored) // 2  # a byte inside one view's stored indices
    data[at] ^= 0xFF
    path.write_bytes(bytes(data))
    got = _views()
    assert cached(got, "indices", folder, {"s": 1}, _indices) == 1  # that view, recomputed
    assert all(torch.equal(g.indices, w.indices) for g, w in zip(got, want, strict=True))
    assert cached(_views(), "indices", folder, {"s": 1}, _indices) == 0  # and the file mended


@pytest.mark.parametrize("damage", ["middle byte", "truncated", "random bytes", "old format"])
def test_a_damaged_cache_file_is_recomputed_never_used(tmp_path, damage):
    from l2g.training.precompute import cached

    folder = tmp_path / "cache"
    cached(_views(), "indices", folder, {"s": 1}, _indices)
    (path,) = folder.glob("indices-*.pt")
    data = bytearray(path.read_bytes())
    if damage == "middle byte":
        data[len(data) // 2] ^= 0xFF
    elif damage == "truncated":
        data = data[: len(data) // 2]
    elif damage == "random bytes":
        data = bytearray(np.random.default_rng(0).bytes(len(data)))
    else:
        buffer = io.BytesIO()
        torch.save({"whatever": torch.zeros(3, dtype=torch.int64)}, buffer)
        data = bytearray(buffer.getvalue())
    path.write_bytes(bytes(data))
    got, want = _views(), _views()
    _indices(want)
    assert cached(got, "indices", folder, {"s": 1}, _indices) >= 1
    assert all(torch.equal(g.indices, w.indices) for g, w in zip(got, want, strict=True))


class _DyingClient:
    """An MLflow client whose server dies once the run has started: every metric, artifact
    and status call after that fails as a dead server's does."""

    def __init__(self) -> None:
        self.failed_calls = 0

    def get_experiment_by_name(self, name):
        return None

    def create_experiment(self, name, **kwargs):
        return "1"

    def create_run(self, experiment_id, **kwargs):
        from types import SimpleNamespace

        return SimpleNamespace(info=SimpleNamespace(run_id="run-1"))

    def log_batch(self, run_id, metrics=(), params=(), tags=()):
        if metrics:
            self.failed_calls += 1
            raise ConnectionError("Connection refused")

    def log_artifact(self, *args):
        self.failed_calls += 1
        raise ConnectionError("Connection refused")

    def set_terminated(self, *args, **kwargs):
        self.failed_calls += 1
        raise ConnectionError("Connection refused")


def test_a_store_dying_mid_run_neither_hangs_nor_kills_the_training(tiny_data, tmp_path, capsys):
    from l2g.tracking.tracker import Tracker

    tracker = Tracker.__new__(Tracker)  # the real logging paths over the dying client
    tracker.root, tracker.uri, tracker.failed = tmp_path, "http://127.0.0.1:1", None
    tracker.client = _DyingClient()
    result = T.train(tiny_config(steps=2), "l2g", 0, tiny_data, tmp_path / "run",
                     tracker=tracker, progress=False)  # fmt: skip
    assert result.checkpoint.is_file() and len(result.history) == 2  # trained to the end
    assert tracker.client.failed_calls == 1 and tracker.failed == "Connection refused"
    warnings = [x for x in capsys.readouterr().err.splitlines() if x.startswith("warning")]
    assert len(warnings) == 1 and "logging metrics at step 1" in warnings[0]
