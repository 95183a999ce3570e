"""The plateau check of the main runs (l2g/evaluation/plateau.py): which checkpoints it evaluates,
the last quarter's change, the points an interrupted run keeps and their times kept out of the
run's folder. The evaluation itself runs for real in the smoke chain
(tests/test_models_pipeline.py), and a second smoke training gives its folder byte for byte."""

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
    run = tmp_path / "runs" / "l2g-0"
    run.mkdir(parents=True, exist_ok=True)
    return P.PlateauCheck(config, "cpu", tmp_path, run / "plateau.json"), calls


def test_only_the_check_steps_are_evaluated_and_kept(tmp_path, monkeypatch) -> None:
    check, calls = _check(tmp_path, monkeypatch, {600: 0.50, 800: 0.52})
    for step in (200, 400, 600, 800):
        check(step, float(step), None)
    assert calls == [600, 800]
    summary = check.summary()
    assert summary["last_quarter_change"] == pytest.approx(0.02) and summary["flat"] is True
    assert [p["step"] for p in summary["points"]] == [600, 800] and summary["views"] == 32
    kept = json.loads((tmp_path / "runs" / "l2g-0" / "plateau.json").read_text())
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
    (tmp_path / "runs" / "l2g-0").mkdir(parents=True)
    (tmp_path / "runs" / "l2g-0" / "plateau.json").write_text(json.dumps({"steps": [300, 400],
        "curve": [{"step": 300, "success_zero": {"10": 0.1}}]}))  # fmt: skip
    check, _ = _check(tmp_path, monkeypatch, {})
    assert check.curve == [] and check.summary()["last_quarter_change"] is None


def test_the_times_go_to_a_sidecar_outside_the_runs_folder(tmp_path, monkeypatch) -> None:
    """Two runs alike but for their wall-clock seconds write the same plateau.json; the
    seconds are in data/runs/<run>.plateau.json, and a resumed run reads them back."""
    written = []
    for wall in (4.458, 0.234):  # the seconds of two identical runs (the issue's)
        folder = tmp_path / f"try{len(written)}"
        check, _ = _check(folder, monkeypatch, {600: 0.5, 800: 0.52})
        check(600, 600 * wall, None)
        check(800, 800 * wall, None)
        run = folder / "runs" / "l2g-0"
        written.append((run / "plateau.json").read_bytes())
        times = json.loads((folder / "runs" / "l2g-0.plateau.json").read_text())
        assert times["curve"] == [{"step": 600, "seconds": 600 * wall},
                                  {"step": 800, "seconds": 800 * wall}]  # fmt: skip
        assert sorted(p.name for p in run.iterdir()) == ["plateau.json"]
    assert written[0] == written[1] and b"seconds" not in written[0]
    resumed, calls = _check(tmp_path / "try0", monkeypatch, {})
    assert calls == [] and [p["seconds"] for p in resumed.curve] == [600 * 4.458, 800 * 4.458]


@pytest.mark.parametrize("model", ["l2g", "gpnet"])
def test_a_second_smoke_training_writes_the_same_bytes(smoke_repo: Path, tmp_path: Path, model):
    """The smoke chain's training run again by `l2g-exp train` into another data folder (the
    same params, seed and data): every file of data/runs/<model>-0/ is the same bytes, the
    checkpoint and the plateau points alike; only the sidecars differ."""
    import shutil

    from tests.conftest import SMOKE_DATA, run

    data = tmp_path / "data"
    shutil.copytree(smoke_repo / SMOKE_DATA / "synthetic", data / "synthetic")
    run(["l2g-exp", "train", model, "--profile", "smoke", "--data-root", str(data),
         "--reports-root", str(tmp_path / "reports")], smoke_repo, timeout=900)  # fmt: skip
    first, second = smoke_repo / SMOKE_DATA / "runs" / f"{model}-0", data / "runs" / f"{model}-0"
    names = sorted(p.name for p in first.iterdir())
    assert names == sorted(p.name for p in second.iterdir()) == ["checkpoint.pt", "plateau.json"]
    for name in names:
        assert (first / name).read_bytes() == (second / name).read_bytes(), name
    assert (second.parent / f"{model}-0.plateau.json").is_file()
