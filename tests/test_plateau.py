"""The plateau check of the main runs (l2g/evaluation/plateau.py): which checkpoints it evaluates,
the last quarter's change, and the points an interrupted run keeps. The evaluation itself runs for
real in the smoke chain (tests/test_models_pipeline.py)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from l2g.evaluation import plateau as P
from l2g.params import load_config

ROOT = Path(__file__).resolve().parents[1]


def test_check_steps_take_the_last_checkpoint_at_or_before_three_quarters() -> None:
    assert P.check_steps(800, 200) == (600, 800)
    assert P.check_steps(12, 5) == (5, 12)  # the smoke profile's
    assert P.check_steps(300, 200) == (200, 300)
    assert P.check_steps(300, 250) == (300,)  # no checkpoint at or before 225
    assert P.check_steps(100, 100) == (100,)


def test_last_quarter_change_is_end_minus_three_quarters() -> None:
    def point(step: int, success: float) -> dict:
        return {"step": step, "success_zero": {"10": success}}

    assert P.last_quarter_change([point(600, 0.5), point(800, 0.56)]) == pytest.approx(0.06)
    assert P.last_quarter_change([point(200, 0.1), point(600, 0.5), point(800, 0.4)]) == (
        pytest.approx(-0.1)
    )
    assert P.last_quarter_change([point(800, 0.4)]) is None
    assert P.last_quarter_change([point(700, 0.1), point(800, 0.4)]) is None  # not at 3/4


def _check(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, scores: dict[int, float]):
    """A PlateauCheck of the default profile's 800 steps whose evaluation returns `scores`
    (the bookkeeping under test; the evaluation is the smoke chain's)."""
    config = load_config(ROOT / "params.yaml")
    config = dataclasses.replace(
        config, train=dataclasses.replace(config.train, steps=800, checkpoint_every=200)
    )
    calls: list[int] = []

    def fake_point(step: int, seconds: float, *_args) -> dict:
        calls.append(step)
        return {"step": step, "seconds": seconds, "views": 32, "views_without_grasps": 1,
                "success_zero": {"10": scores[step]}}  # fmt: skip

    monkeypatch.setattr(P, "validation_point", fake_point)
    return P.PlateauCheck(config, "cpu", tmp_path, tmp_path / "plateau.json"), calls


def test_only_the_check_steps_are_evaluated_and_kept(tmp_path, monkeypatch) -> None:
    check, calls = _check(tmp_path, monkeypatch, {600: 0.50, 800: 0.52})
    for step in (200, 400, 600, 800):
        check(step, float(step), None)
    assert calls == [600, 800]
    summary = check.summary()
    assert summary["last_quarter_change"] == pytest.approx(0.02) and summary["flat"] is True
    assert [p["step"] for p in summary["points"]] == [600, 800] and summary["views"] == 32
    kept = json.loads((tmp_path / "plateau.json").read_text())
    assert kept["steps"] == [600, 800] and len(kept["curve"]) == 2


def test_a_resumed_run_keeps_its_three_quarter_point(tmp_path, monkeypatch) -> None:
    first, _ = _check(tmp_path, monkeypatch, {600: 0.40, 800: 0.0})
    first(600, 600.0, None)  # interrupted after its 600th step
    resumed, calls = _check(tmp_path, monkeypatch, {600: 0.0, 800: 0.50})
    resumed(800, 800.0, None)
    assert calls == [800]
    assert resumed.summary()["last_quarter_change"] == pytest.approx(0.10)
    assert resumed.summary()["flat"] is False


def test_a_restarted_run_replaces_every_point(tmp_path, monkeypatch) -> None:
    old, _ = _check(tmp_path, monkeypatch, {600: 0.9, 800: 0.9})
    old(600, 600.0, None)
    old(800, 800.0, None)
    new, calls = _check(tmp_path, monkeypatch, {600: 0.3, 800: 0.31})
    new(600, 600.0, None)
    new(800, 800.0, None)
    assert calls == [600, 800]
    assert [p["success_zero"] for p in new.summary()["points"]] == [0.3, 0.31]


def test_points_of_other_check_steps_are_not_read(tmp_path, monkeypatch) -> None:
    (tmp_path / "plateau.json").write_text(json.dumps({"steps": [300, 400], "curve": [
        {"step": 300, "success_zero": {"10": 0.1}}]}))  # fmt: skip
    check, _ = _check(tmp_path, monkeypatch, {})
    assert check.curve == [] and check.summary()["last_quarter_change"] is None
