"""The budget study (l2g.studies.budget, `l2g-exp budget`): settings, run sizing, the plateau test,
the choice and the report on hand-made runs, and the real study on the smoke profile."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from l2g.cli import app
from l2g.config import BudgetSetting, Config, ConfigError
from l2g.params import config_from_dict, default_params
from l2g.studies import budget as B
from tests.conftest import SMOKE_DATA

ROOT = Path(__file__).resolve().parents[1]


def test_a_setting_changes_only_what_it_names_and_keeps_m_and_nn_in_proportion():
    cfg = Config()
    assert B.setting_config(cfg, BudgetSetting()) == cfg
    large = B.setting_config(cfg, BudgetSetting(points=2048, npoint_factor=0.25))
    assert large.model.points == 2048 and large.model.encoder.npoint_factor == 0.25
    assert (large.model.l2g.m, large.model.l2g.nn) == (100, 20)  # 50, 10 at 1024 points
    small = B.setting_config(cfg, BudgetSetting(points=512, npoint_factor=0.0625))
    assert (small.model.l2g.m, small.model.l2g.nn) == (25, 5)
    assert large.train == cfg.train and large.model.gpnet == cfg.model.gpnet
    tuned = B.setting_config(cfg, BudgetSetting(batch_size=12, lr=2e-3, lr_halvings=0, t_lr=0.1))
    assert (tuned.train.batch_size, tuned.train.lr, tuned.train.t_lr) == (12, 2e-3, 0.1)
    assert tuned.train.lr_halve_every == cfg.train.steps  # never halved within the run
    four = B.setting_config(cfg, BudgetSetting(lr_halvings=4)).train
    assert (four.steps - 1) // four.lr_halve_every == 4  # halved 4 times, as the default's 160


def test_params_settings_list_only_their_changes():
    params = default_params()
    assert params["budget"]["settings"]["default"] == {}
    assert params["budget"]["settings"]["small"] == {"points": 512, "npoint_factor": 0.0625}
    assert params["budget"]["settings"]["large"] == {"points": 2048, "npoint_factor": 0.25}
    data = json.loads(json.dumps(params))
    data["budget"]["settings"]["bad"] = {"batch_size": 0}
    with pytest.raises(ConfigError, match="batch_size must be >= 1"):
        config_from_dict(data)
    data["budget"]["settings"]["bad"] = {"widht_factor": 1.0}
    with pytest.raises(ConfigError, match="unknown key 'budget.settings.bad.widht_factor'"):
        config_from_dict(data)
    data = json.loads(json.dumps(params))
    data["budget"]["settings"] = {"a b": {}}
    with pytest.raises(ConfigError, match="not a plain name"):
        config_from_dict(data)


def test_runs_skip_a_setting_that_changes_nothing_a_model_uses():
    cfg = Config()
    keys = [(model, name) for model, name, _ in B.runs(cfg)]
    assert ("l2g", "wide") in keys and ("gpnet", "wide") in keys
    assert ("l2g_deco", "wide") not in keys  # DeCo has no PointNet++ encoder to widen
    assert ("l2g_deco", "small") in keys and ("gpnet_deco", "batch12") in keys
    assert [k for k in keys if k[0] == "gpnet"] == [
        ("gpnet", "default"), ("gpnet", "small"), ("gpnet", "large"), ("gpnet", "wide"),
        ("gpnet", "batch12"),
    ]  # fmt: skip
    with pytest.raises(ConfigError, match="not in budget.settings"):
        B.runs(cfg, settings=["nope"])
    with pytest.raises(ConfigError, match="unknown"):
        B.runs(cfg, models=["pointnet"])


def test_a_run_is_sized_to_its_budget_in_equal_parts():
    assert B.sized_steps(240.0, 0.3, 4, 10, 10**6) == (800, 200)
    steps, every = B.sized_steps(100.0, 0.37, 4, 10, 10**6)  # 270 steps fit: 4 parts of 60
    assert (steps, every) == (240, 60) and every % 10 == 0
    assert B.sized_steps(1.0, 10.0, 4, 10, 10**6) == (4, 1)  # at least one step a part
    assert B.sized_steps(240.0, 1e-6, 4, 10, 600) == (600, 150)  # never past `most`
    with pytest.raises(ValueError, match="cannot size the run"):
        B.sized_steps(240.0, 0.0, 4, 10, 600)  # a probe rounded to nothing


def _point(step: int, success: float, empty: int = 0, views: int = 32) -> dict:
    return {"step": step, "seconds": step * 0.3, "views": views, "views_without_grasps": empty,
            "grasps_per_view": 3.0, "success": {"10": success}, "success_zero": {"10": success},
            "coverage": {"10": 0.1}, "val_loss": 1.0 - success}  # fmt: skip


def _run(model: str, setting: str, finals: list[float], **settings) -> dict:
    curve = [_point(100 * (i + 1), s) for i, s in enumerate(finals)]
    change = B.last_quarter_change(curve)
    base = {"points": 2048, "npoint_factor": 0.25, "width_factor": 0.5, "m": 100, "nn": 20,
            "batch_size": 6, "lr": 1e-3, "lr_halve_every": 80, "t_lr": 0.02,
            "sigma_floor": 0.01}  # fmt: skip
    return {"run": f"{model}.{setting}", "model": model, "setting": setting, "changes": {},
            "profile": "p", "budget_seconds": 120.0, "probe_seconds_per_step": 0.3,
            "steps": 400, "settings": {**base, **settings}, "curve": curve,
            "last_quarter_change": change, "flat": abs(change) <= B.FLAT}  # fmt: skip


def test_the_plateau_test_reads_the_last_quarter():
    curve = [_point(s, v) for s, v in ((100, 0.1), (200, 0.3), (300, 0.50), (400, 0.52))]
    assert B.last_quarter_change(curve) == pytest.approx(0.02)
    assert B.last_quarter_change(curve[:1]) is None


def test_the_choice_is_the_best_final_figure_and_says_whether_it_is_flat():
    rising = _run("l2g", "wide", [0.1, 0.3, 0.5, 0.7], width_factor=1.0)  # best, still rising
    flat = _run("l2g", "small", [0.4, 0.5, 0.6, 0.61], points=1024)
    stuck = _run("l2g", "default", [0.1, 0.1, 0.1, 0.1])  # flat at a low level: no better
    best, why = B.choose([rising, flat, stuck])
    assert best is rising and "not yet on its plateau" in why
    best, why = B.choose([flat, stuck])
    assert best is flat and "61.0%, on its plateau" in why


def test_the_report_has_every_setting_the_choice_and_a_png_per_model(tmp_path: Path):
    folder = tmp_path / "reports" / "budget"
    folder.mkdir(parents=True)
    runs = [_run("l2g", "default", [0.2, 0.3, 0.4, 0.41]),
            _run("l2g", "small", [0.3, 0.5, 0.6, 0.62], points=1024),
            _run("l2g", "wide", [0.1, 0.2, 0.3, 0.45], width_factor=1.0),
            _run("gpnet", "default", [0.2, 0.2, 0.25, 0.26])]  # fmt: skip
    for run in runs:
        (folder / f"{run['run']}.json").write_text(json.dumps(run))
    written = B.write_report(tmp_path / "reports", "p", "abc1234")
    assert [p.name for p in written] == ["budget.md", "l2g.png", "gpnet.png"]
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in written[1:])
    text = written[0].read_text()
    assert "Profile `p`, commit `abc1234`" in text and "## l2g" in text and "## gpnet" in text
    assert "Chosen: **small**" in text and "Chosen: **default**" in text
    assert "| small | - | 1024 | 100 | 20 | 6 | 0.300 | 400 | 62.0 | 62.0 | 0 of 32 |" in text
    assert "| +2.0 | yes |" in text and "| +15.0 | no |" in text
    assert "Scaled down (small, 62.0%, plateau yes) beats the paper's widths (wide" in text
    with pytest.raises(ValueError, match="no budget runs of profile 'other'"):
        B.write_report(tmp_path / "reports", "other", "abc1234")
    (folder / "broken.json").write_text("{")
    with pytest.raises(ValueError, match="broken.json: not a budget run"):
        B.read_runs(tmp_path / "reports")
    (folder / "broken.json").write_text('{"profile": "p", "curve": []}')  # no point yet
    with pytest.raises(ValueError, match="broken.json: a budget run without validation points"):
        B.read_runs(tmp_path / "reports")


def test_the_budget_study_on_the_smoke_profile(smoke_repo: Path, tmp_path: Path):
    """Every model family under two settings with tiny time limits, on the smoke data:
    the curves on the validation objects, the report, MLflow, and a second call reusing
    the finished runs."""
    reports = tmp_path / "reports"
    args = ["budget", "--params", str(smoke_repo / "params.yaml"), "--profile", "smoke",
            "--data-root", str(smoke_repo / SMOKE_DATA), "--reports-root", str(reports),
            "--setting", "default", "--setting", "small", "--workers", "1"]  # fmt: skip
    out = CliRunner().invoke(app, args)
    assert out.exit_code == 0, out.output
    runs = {r["run"]: r for r in B.read_runs(reports, "smoke")}
    families = ("l2g", "gpnet", "l2g_deco", "gpnet_deco")
    assert set(runs) == {f"{m}.{s}" for m in families for s in ("default", "small")}
    for run in runs.values():
        assert len(run["curve"]) == 2 and run["steps"] % 2 == 0  # budget.evals: 2
        # a measured time: no upper bound (machines differ 2x, and a busy one far more)
        assert 0.0 < run["probe_seconds_per_step"] and run["steps"] <= 50 * 12
        assert [p["step"] for p in run["curve"]] == [run["steps"] // 2, run["steps"]]
        end = run["curve"][-1]
        assert end["views"] == 3  # one view of each of the 3 validation objects
        assert 0.0 <= end["success_zero"]["10"] <= 1.0 and end["val_loss"] is not None
        assert run["curve"][0]["seconds"] < end["seconds"] == run["train_seconds"]
    assert runs["l2g.small"]["settings"]["points"] == 256
    assert runs["l2g.small"]["settings"]["m"] == 12  # 24 at 512 points
    text = (reports / "budget.md").read_text()
    assert all(f"## {m}" in text for m in families) and text.count("Chosen: **") == 4
    assert all((reports / "budget" / f"{m}.png").is_file() for m in families)

    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    exp = client.get_experiment_by_name("budget")
    found = {r.info.run_name: r for r in client.search_runs([exp.experiment_id])}
    assert {f"train-{key}" for key in runs} <= set(found)
    history = client.get_metric_history(
        found["train-l2g.default"].info.run_id, "val/sim_success_10_no_grasp_as_0"
    )
    assert len(history) == 2

    again = CliRunner().invoke(app, args)  # finished runs are read back, not run again
    assert again.exit_code == 0, again.output
    assert {r["run"]: r["train_seconds"] for r in B.read_runs(reports, "smoke")} == {
        k: r["train_seconds"] for k, r in runs.items()
    }
    bad = CliRunner().invoke(app, [*args[:9], "--setting", "nope"])
    assert bad.exit_code == 2 and "not in budget.settings" in bad.output


def test_budget_setting_defaults_are_the_profile(tmp_path: Path):
    cfg = dataclasses.replace(Config(), profile="p")
    assert B.setting_config(cfg, cfg.budget.settings["default"]) == cfg


def test_the_budget_stage_is_outside_the_default_chain():
    import yaml

    root = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    assert "budget" not in root  # `dvc repro` leaves it out; `dvc repro budget/dvc.yaml` runs it
    stage = yaml.safe_load((ROOT / "budget" / "dvc.yaml").read_text())["stages"]["budget"]
    assert stage["wdir"] == ".." and stage["cmd"] == "l2g-exp budget"
    assert {"budget", "model", "train", "evaluate"} <= set(stage["params"])
    assert "data/pretrain/deco.pt" in stage["deps"] and "l2g/studies/budget.py" in stage["deps"]
