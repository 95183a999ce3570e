"""Tests for l2g.tracking.recording: gripper wireframes by hand, top-k counts, .rrd files written,
verified and read back, atomic writes, and the viewer's refusals without a display."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from l2g.data.sim import OUTCOME_NAMES
from l2g.grasp import quat_wxyz_to_matrix
from l2g.tracking import recording as rec

IDENTITY = np.array([[1.0, 0.0, 0.0, 0.0]])
CENTRE = np.array([[0.0, 0.0, 0.05]])
S = np.sqrt(0.5)


def random_views(rng: np.random.Generator) -> list[dict]:
    """Three views: 20 simulated grasps, none, and 3 without outcomes."""
    views = []
    for name, n, simulated in (
        ("a/view_0", 20, True),
        ("a/view_1", 0, True),
        ("b/view_0", 3, False),
    ):
        q = rng.normal(size=(n, 4))
        views.append(
            {
                "name": name,
                "points": rng.uniform(-0.05, 0.05, size=(64, 3)),
                "centres": rng.uniform(-0.05, 0.05, size=(n, 3)),
                "quaternions_wxyz": q / np.linalg.norm(q, axis=1, keepdims=True),
                "widths": rng.uniform(0.0, 0.1, size=n),
                "scores": np.sort(rng.random(n))[::-1],
                "sim_outcome": rng.integers(0, len(OUTCOME_NAMES), size=n) if simulated else None,
            }
        )
    return views


def rows_at(path: Path, entity: str) -> dict[int, dict]:
    """{view time: {component: value}} of one entity, read back from the .rrd chunks."""
    out: dict[int, dict] = {}
    for chunk in RrdReader(path).store().stream().to_chunks():
        if chunk.entity_path.lstrip("/") != entity:
            continue
        table = chunk.to_record_batch().to_pydict()
        for i, t in enumerate(table["view"]):
            out.setdefault(t, {}).update(
                {k: v[i] for k, v in table.items() if ":" in k and v[i] is not None}
            )
    return out


def packed(rgb: np.ndarray) -> list[int]:
    """(N, 3) uint8 -> Rerun's packed 0xRRGGBBAA colours (opaque)."""
    r, g, b = np.asarray(rgb, dtype=np.uint32).T
    return ((r << 24) | (g << 16) | (b << 8) | 0xFF).tolist()


def test_gripper_identity_by_hand():
    fingers, stem = rec.gripper_lines(CENTRE, IDENTITY, np.array([0.04]))
    np.testing.assert_allclose(
        fingers,
        [[-0.02, 0, 0.041], [-0.02, 0, 0.089], [0.02, 0, 0.089], [0.02, 0, 0.041]],
        atol=1e-12,
    )
    np.testing.assert_allclose(stem, [[0, 0, 0.089], [0, 0, 0.129]], atol=1e-12)


def test_gripper_quarter_turn_about_z_closes_along_y():
    fingers, stem = rec.gripper_lines(CENTRE, np.array([[S, 0, 0, S]]), np.array([0.04]))
    np.testing.assert_allclose(fingers[[0, 3]], [[0, -0.02, 0.041], [0, 0.02, 0.041]], atol=1e-12)
    np.testing.assert_allclose(stem, [[0, 0, 0.089], [0, 0, 0.129]], atol=1e-12)


def test_gripper_quarter_turn_about_y_approaches_along_minus_x():
    # R_y(90): X -> -z, Z -> +x, so the palm sits on +x and the fingertips point to -x.
    fingers, stem = rec.gripper_lines(CENTRE, np.array([[S, 0, S, 0]]), np.array([0.04]))
    np.testing.assert_allclose(fingers[[0, 3]], [[-0.009, 0, 0.07], [-0.009, 0, 0.03]], atol=1e-12)
    np.testing.assert_allclose(stem, [[0.039, 0, 0.05], [0.079, 0, 0.05]], atol=1e-12)


def test_gripper_vectorised_matches_one_by_one():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(5, 4))
    c = rng.normal(size=(5, 3))
    w = rng.uniform(0.0, 0.1, size=5)
    batch = rec.gripper_lines(c, q, w)
    assert len(batch) == rec.STRIPS_PER_GRASP * 5
    for i in range(5):
        one = rec.gripper_lines(c[i : i + 1], q[i : i + 1], w[i : i + 1])
        np.testing.assert_allclose(batch[2 * i], one[0])
        np.testing.assert_allclose(batch[2 * i + 1], one[1])
        # the fingertips sit at centre -+ w/2 X, pulled back along Z by the tip offset
        r = quat_wxyz_to_matrix(q[i])
        half = np.clip(w[i], rec.MIN_WIDTH, rec.MAX_WIDTH) / 2
        np.testing.assert_allclose(batch[2 * i][0], c[i] - half * r[:, 0] - 0.009 * r[:, 2])


def test_gripper_widths_clipped_and_empty():
    wide, _, narrow, _ = rec.gripper_lines(
        np.zeros((2, 3)), np.repeat(IDENTITY, 2, axis=0), np.array([0.2, 0.0])
    )
    assert wide[3, 0] - wide[0, 0] == pytest.approx(0.085)
    assert narrow[3, 0] - narrow[0, 0] == pytest.approx(0.002)
    assert rec.gripper_lines(np.zeros((0, 3)), np.zeros((0, 4)), np.zeros(0)) == []
    with pytest.raises(ValueError, match="quats_wxyz"):
        rec.gripper_lines(CENTRE, np.zeros((1, 3)), np.array([0.04]))


def test_top_count():
    assert rec.top_count(0, 10) == 0
    assert rec.top_count(5, 10) == 1
    assert rec.top_count(100, 30) == 30
    assert rec.top_count(7, 100) == 7
    assert rec.TOP_K == (10, 30, 50, 100)


def test_colours():
    assert rec.OUTCOME_COLOURS.shape == (len(OUTCOME_NAMES), 3)
    assert rec.OUTCOME_COLOURS.dtype == np.uint8
    colours = {tuple(c) for c in rec.OUTCOME_COLOURS.tolist()} | {tuple(rec.UNSIMULATED_COLOUR)}
    assert len(colours) == len(OUTCOME_NAMES) + 1
    r, g, b = rec.OUTCOME_COLOURS[0].tolist()
    assert g > r and g > b  # success is green


def test_record_predictions(tmp_path: Path):
    views = random_views(np.random.default_rng(1))
    path = rec.record_predictions(tmp_path / "out" / "preds.rrd", views)
    assert path == tmp_path / "out" / "preds.rrd"
    assert [p.name for p in path.parent.iterdir()] == ["preds.rrd"]  # no temporary file left
    rec.verify_rrd(path)
    paths = rec.entity_paths(path)
    levels = {f"grasps/top_{k:03d}" for k in rec.TOP_K}
    assert {"cloud", "description", "view_name"} | levels <= paths
    assert not any(p.startswith("/") and p != "/" for p in paths)

    top10, top100 = rows_at(path, "grasps/top_010"), rows_at(path, "grasps/top_100")
    # view 0: the best 2 and all 20 simulated grasps, two strips each, coloured by outcome
    assert len(top10[0]["LineStrips3D:strips"]) == 4
    assert len(top100[0]["LineStrips3D:strips"]) == 40
    expected = np.repeat(rec.OUTCOME_COLOURS[views[0]["sim_outcome"]], 2, axis=0)
    assert top100[0]["LineStrips3D:colors"] == packed(expected)
    # view 1 has no grasps: every level is cleared, so view 0's grasps do not linger
    for k in rec.TOP_K:
        at = rows_at(path, f"grasps/top_{k:03d}")[1]
        assert "Clear:is_recursive" in at and "LineStrips3D:strips" not in at
    # view 2: 3 unsimulated grasps, at least one per level, grey
    assert len(top10[2]["LineStrips3D:strips"]) == 2
    assert top100[2]["LineStrips3D:colors"] == packed([rec.UNSIMULATED_COLOUR] * 6)
    names = rows_at(path, "view_name")
    assert [names[t]["TextDocument:text"] for t in range(3)] == [[v["name"]] for v in views]


def test_record_predictions_rejects_bad_views(tmp_path: Path):
    views = random_views(np.random.default_rng(2))
    views[0]["scores"] = views[0]["scores"][::-1]
    with pytest.raises(ValueError, match="descending"):
        rec.record_predictions(tmp_path / "p.rrd", views)
    with pytest.raises(ValueError, match="ks"):
        rec.record_predictions(tmp_path / "p.rrd", views[1:], ks=(0, 50))
    assert not list(tmp_path.iterdir())


def test_failed_write_keeps_previous_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    views = random_views(np.random.default_rng(3))
    path = rec.record_predictions(tmp_path / "p.rrd", views)
    before = path.read_bytes()

    def crash(*args, **kwargs):
        raise RuntimeError("crash while logging")

    monkeypatch.setattr(rec, "_log_grasps", crash)
    with pytest.raises(RuntimeError, match="crash"):
        rec.record_predictions(path, views)
    with pytest.raises(RuntimeError, match="crash"):
        rec.record_predictions(tmp_path / "new.rrd", views)
    assert [p.name for p in tmp_path.iterdir()] == ["p.rrd"]
    assert path.read_bytes() == before


def test_several_recordings_in_one_process(tmp_path: Path):
    views = random_views(np.random.default_rng(4))
    a = rec.record_predictions(tmp_path / "a.rrd", views[:1])
    b = rec.record_predictions(tmp_path / "b.rrd", views[2:])
    ids = [RrdReader(p).recordings()[0].recording_id for p in (a, b)]
    assert ids[0] != ids[1]
    assert len(rows_at(a, "view_name")) == 1 and len(rows_at(b, "view_name")) == 1


def test_record_scalars(tmp_path: Path):
    rows = [{"step": s, "loss": 1.0 / (s + 1)} for s in range(5)] + [{"step": 9, "acc": 0.5}]
    path = rec.record_scalars(tmp_path / "curves" / "train.rrd", rows)
    rec.verify_rrd(path)
    assert rec.entity_paths(path) == {"train/loss", "train/acc"}
    assert [p.name for p in path.parent.iterdir()] == ["train.rrd"]
    with pytest.raises(ValueError, match="integer step"):
        rec.record_scalars(tmp_path / "bad.rrd", [{"step": 1.5, "loss": 0.1}])
    with pytest.raises(ValueError, match="'loss' must be a float"):
        rec.record_scalars(tmp_path / "bad.rrd", [{"step": 1, "loss": "x"}])


def test_verify_rrd_rejects_garbage_empty_and_missing(tmp_path: Path):
    garbage = tmp_path / "garbage.rrd"
    garbage.write_bytes(b"not a recording" * 100)
    with pytest.raises(rec.RecordingError, match="garbage.rrd") as info:
        rec.verify_rrd(garbage)
    assert "RRF2" in str(info.value)  # the tool's own explanation comes along
    empty = tmp_path / "empty.rrd"
    empty.touch()
    with pytest.raises(rec.RecordingError, match="empty.rrd"):
        rec.verify_rrd(empty)
    with pytest.raises(rec.RecordingError, match="missing.rrd"):
        rec.verify_rrd(tmp_path / "missing.rrd")
    with pytest.raises(rec.RecordingError, match="missing.rrd"):
        rec.entity_paths(tmp_path / "missing.rrd")


def test_open_viewer_refuses_without_display(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    path = rec.record_scalars(tmp_path / "train.rrd", [{"step": 0, "loss": 1.0}])
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(rec.RecordingError, match="no display") as info:
        rec.open_viewer(path)
    assert "rerun train.rrd" in str(info.value) and "pip install rerun-sdk" in str(info.value)
    assert f"l2g-exp view {path} --web" in str(info.value)


def test_open_viewer_refuses_missing_or_not_rrd(tmp_path: Path):
    with pytest.raises(rec.RecordingError, match="missing.rrd"):
        rec.open_viewer(tmp_path / "missing.rrd")
    other = tmp_path / "notes.txt"
    other.write_text("x")
    with pytest.raises(rec.RecordingError, match=r"notes\.txt.*\.rrd"):
        rec.open_viewer(other)


class StillRunning:
    """A stand-in for the viewer's Popen: a process that has not exited."""

    def wait(self, timeout: float | None = None) -> int:
        raise subprocess.TimeoutExpired("rerun", timeout)


def test_open_viewer_starts_rerun(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    path = rec.record_scalars(tmp_path / "train.rrd", [{"step": 0, "loss": 1.0}])
    monkeypatch.setenv("DISPLAY", ":0")
    started = []

    def popen(cmd, **kwargs):
        started.append(cmd)
        return StillRunning()

    monkeypatch.setattr(subprocess, "Popen", popen)
    rec.open_viewer(path)
    assert len(started) == 1
    assert Path(started[0][0]).name == "rerun"
    # the file, and the viewer's own gRPC server on 127.0.0.1 rather than every interface
    assert started[0][1:] == [str(path), "--bind", "127.0.0.1"]
