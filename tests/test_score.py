"""`l2g-exp score`: another method's grasps scored with the evaluate stage's metrics. On the
evaluate stage's own prediction files it gives back that stage's metrics; bad folders and
files are one-line errors naming them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from l2g.cli import app
from l2g.evaluation.score import ScoreError, prediction_files, read_prediction, score_set
from l2g.params import load_config
from tests.conftest import SMOKE_DATA, SMOKE_PARAMS, SMOKE_REPORTS

pytestmark = pytest.mark.slow
SAME = ("views", "views_without_grasps", "sim_success", "rule_success", "rule_success_strict",
        "coverage", "coverage_strict", "counted_as_zero", "random_candidate", "grasps_per_view",
        "simulated", "sim_estimated", "test_set", "views_per_object")  # fmt: skip


@pytest.mark.parametrize("test_set", ["synthetic", "external"])
def test_score_gives_back_the_evaluate_stages_metrics(smoke_repo: Path, test_set: str):
    config = load_config(smoke_repo / SMOKE_PARAMS)
    folder = smoke_repo / SMOKE_DATA / "eval" / "l2g-0" / test_set / "predictions"
    summary, rows = score_set(
        folder, smoke_repo / SMOKE_DATA, test_set, config.evaluate, config.train.visible_radius
    )
    stage = json.loads(
        (smoke_repo / SMOKE_REPORTS / "metrics" / f"l2g-0-{test_set}.json").read_text()
    )
    for key in SAME:
        assert summary[key] == stage[key], key
    for obj, block in stage["objects"].items():
        for key in ("sim_success", "rule_success", "coverage", "counted_as_zero"):
            assert summary["objects"][obj][key] == block[key], (obj, key)
    assert summary["views_without_file"] == 0 and summary["inference_ms"] is None
    assert all(r["file"] for r in rows)


def test_the_score_command_writes_a_table_row_and_an_mlflow_run(smoke_repo: Path, tmp_path: Path):
    from mlflow.tracking import MlflowClient

    from l2g.report import tables as report
    from l2g.report.common import zero_value

    source = smoke_repo / SMOKE_DATA / "eval" / "gpnet-0" / "synthetic" / "predictions"
    mine = tmp_path / "mine"
    mine.mkdir()
    files = sorted(source.glob("*.npz"))
    for path in files[1:]:  # one view left without a file: a view without a grasp
        p = np.load(path)
        np.savez(mine / path.name, centres=p["centres"], quaternions_wxyz=p["quaternions_wxyz"],
                 scores=-p["scores"])  # any score range; the order is what counts  # fmt: skip
    reports = tmp_path / "reports"
    smoke = ["--params", str(smoke_repo / "params.yaml"), "--profile", "smoke"]
    roots = ["--data-root", str(smoke_repo / SMOKE_DATA), "--reports-root", str(reports)]
    args = ["score", str(mine), "--name", "my_method", "--set", "synthetic", *smoke, *roots,
            "--workers", "1"]  # fmt: skip
    out = CliRunner().invoke(app, args)
    assert out.exit_code == 0, out.output
    assert "my_method on synthetic-test" in out.output and "(1 without a file)" in out.output
    metrics = json.loads((reports / "metrics" / "scored.my_method-synthetic.json").read_text())
    assert metrics["model"] == "my_method" and metrics["views_without_file"] == 1
    assert metrics["views_without_grasps"] >= 1
    rows = report.table_rows([metrics])
    assert any(r["model"] == "my_method" and r["metric"] == "sim_success" for r in rows)
    at_10 = zero_value(metrics, "sim_success", "10")  # a view without a grasp counted as 0
    assert report.headline([metrics]) == {
        "my_method": None if at_10 is None else round(100 * at_10, 1)
    }
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    exp = client.get_experiment_by_name("main")
    found = [r for r in client.search_runs([exp.experiment_id])
             if r.info.run_name == "score-my_method-synthetic"]  # fmt: skip
    assert len(found) == 1 and found[0].data.tags["stage"] == "score"
    # a name the suite's own runs use is refused before anything is written
    bad = CliRunner().invoke(app, [*args[:3], "l2g-0", *args[4:]])
    assert bad.exit_code == 2 and "--name 'l2g-0'" in bad.output


def test_malformed_predictions_are_errors_naming_the_file(smoke_repo: Path, tmp_path: Path):
    from l2g.data.dataset import DataSet

    ds = DataSet(smoke_repo / SMOKE_DATA / "synthetic")
    obj = ds.objects("test")[0]["id"]
    good = {"centres": np.zeros((2, 3)), "quaternions_wxyz": np.tile([1.0, 0, 0, 0], (2, 1)),
            "scores": np.array([0.1, 0.9])}  # fmt: skip
    cases = {
        "shapes": ({**good, "scores": np.zeros(3)}, r"expected centres \(G, 3\)"),
        "nan": ({**good, "centres": np.full((2, 3), np.nan)}, "NaN or infinite"),
        "norm": ({**good, "quaternions_wxyz": np.ones((2, 4))}, "unit quaternions"),
        "missing": ({"centres": good["centres"]}, "not a prediction file"),
    }
    for case, (arrays, message) in cases.items():
        path = tmp_path / case / f"{obj}_v0.npz"
        path.parent.mkdir()
        np.savez(path, **arrays)
        with pytest.raises(ScoreError, match=message) as err:
            read_prediction(path)
        assert str(path) in str(err.value)
    ok = tmp_path / "ok" / f"{obj}_v0.npz"
    ok.parent.mkdir()
    np.savez(ok, **good)
    p = read_prediction(ok)
    assert list(p.scores) == [0.9, 0.1]  # ranked by score
    for name, message in ((f"{obj}_v99.npz", "is not a view of"), ("x.npz", "name it"),
                          ("nobody_v0.npz", "is not a view of")):  # fmt: skip
        folder = tmp_path / f"f-{name}"
        folder.mkdir()
        np.savez(folder / name, **good)
        with pytest.raises(ScoreError, match=message):
            prediction_files(folder, ds, "test")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ScoreError, match="no <object>_v<view>.npz"):
        prediction_files(empty, ds, "test")
    with pytest.raises(ScoreError, match="not a folder"):
        prediction_files(tmp_path / "none", ds, "test")


def test_the_authors_evaluator_files_score_the_same(smoke_repo: Path, tmp_path: Path):
    """test_l2g.py's output, view<v>/<shape>.npz with centers, quaternions, widths, scores."""
    config = load_config(smoke_repo / SMOKE_PARAMS)
    source = smoke_repo / SMOKE_DATA / "eval" / "l2g-0" / "synthetic" / "predictions"
    for path in source.glob("*.npz"):
        shape, view = path.stem.rsplit("_v", 1)
        p = np.load(path)
        (tmp_path / f"view{view}").mkdir(exist_ok=True)
        arrays = {"widths": p["widths"], "centers": p["centres"],
                  "quaternions": p["quaternions_wxyz"], "scores": p["scores"]}  # fmt: skip
        np.savez(tmp_path / f"view{view}" / f"{shape}.npz", **arrays)
    args = (smoke_repo / SMOKE_DATA, "synthetic", config.evaluate, config.train.visible_radius)
    theirs, _ = score_set(tmp_path, *args)
    ours, _ = score_set(source, *args)
    for key in SAME:
        assert theirs[key] == ours[key], key
