"""`l2g-exp bench scale`: a profile's units of work times per-unit costs, checked by hand on
the smoke profile's sizes with round rates, and the committed reports as the rates' source."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from l2g.cli import app
from l2g.params import load_config
from l2g.studies.scale import Job, Rates, duration, makespan, measured_rates, parts, table

ROOT = Path(__file__).resolve().parents[1]
RATES = Rates(
    object_s={"synthetic": 1.0, "external": 2.0},
    view_s={"synthetic": 0.1, "external": 0.2},
    trials_per_s={"synthetic": 10.0, "external": 20.0},
    predict_s={"l2g/pointnet2": 0.5, "l2g/deco": 1.0, "gpnet/pointnet2": 2.0, "gpnet/deco": 4.0},
    grasps_per_view=10.0,
    gpu_shapes_per_s=2.0,
)


@pytest.fixture(scope="module")
def smoke():
    config = load_config(ROOT / "params.yaml", "smoke")
    # the sizes the arithmetic below is done with
    assert len(config.objects.synthetic.categories) == 3 and config.objects.external.count == 2
    assert config.render.views == 2 and config.annotate.candidates == 90
    assert config.train.seeds == (0,) and (config.train.steps, config.train.batch_size) == (12, 2)
    assert config.studies.steps == 6 and (config.pretrain.steps, config.pretrain.batch_size) == (
        4,
        4,
    )
    return config


def test_each_part_is_its_units_times_its_cost(smoke) -> None:
    got = {p.name: p.seconds for p in parts(smoke, RATES)}
    # 9 procedural objects (3 categories x 1 train, val, test), 2 external (2 meshes x 1 pose)
    assert got["objects"] == pytest.approx(9 * 1.0 + 2 * 2.0)
    assert got["rendering"] == pytest.approx(9 * 2 * 0.1 + 2 * 2 * 0.2)
    assert got["annotation"] == pytest.approx(9 * 90 / 10 + 2 * 90 / 20)
    # a view: its prediction + 10 grasps simulated; test views 6 procedural, 4 external; an L2G
    # run also predicts the 6 validation views (its threshold's calibration)
    sim = {"synthetic": 6 * 10 / 10, "external": 4 * 10 / 20}
    main = {  # predictions x seconds + simulation, both sets
        "l2g": 16 * 0.5, "gpnet": 10 * 2.0, "l2g_deco": 16 * 1.0, "gpnet_deco": 10 * 4.0,
    }  # fmt: skip
    # the synthetic test split only: 4 L2G runs (reference, FPS, one M, one nn), GPNet at 0.5
    studies = {"l2g": 4 * (12 * 0.5), "gpnet": 6 * 2.0}
    evaluation = sum(main.values()) + 4 * sum(sim.values())
    evaluation += sum(studies.values()) + 5 * sim["synthetic"]
    assert got["evaluation"] == pytest.approx(evaluation)
    # 4 main runs x 12 steps + 5 study runs x 6 steps, batch 2, at 2 shapes a second
    assert got["training"] == pytest.approx((4 * 12 + 5 * 6) * 2 / 2.0)
    assert got["DeCo pretraining"] == pytest.approx(4 * 4 / 2.0)


def test_gpus_take_runs_longest_first_and_pretrained_ones_after_the_pretraining() -> None:
    assert makespan([Job(3), Job(2), Job(2)], 1) == 7
    assert makespan([Job(2), Job(3), Job(2)], 2) == 4  # 3 | 2 + 2
    pretraining = Job(5, pretraining=True)
    assert makespan([Job(1, pretrained=True), Job(4), pretraining], 1) == 10
    assert makespan([Job(1, pretrained=True), Job(4), pretraining], 2) == 6  # 5 + 1 | 4
    assert makespan([Job(1, pretrained=True), pretraining], 3) == 6  # waits with GPUs free
    assert makespan([Job(1), pretraining], 3) == 5


def test_the_table_shows_the_arithmetic_and_divides_by_the_workers(smoke) -> None:
    text = table(smoke, RATES, workers=(1, 13), gpus=(1, 2))
    assert "| objects | 9 synthetic x 1.00 s + 2 external x 2.00 s | 13 s | 1 s |" in text
    assert (
        "| annotation | 810 trials / 10 trials/s + 180 trials / 20 trials/s | 1.5 min | 7 s |"
        in text
    )
    assert "9 runs (4 main x 12 steps, 5 study runs 30) x batch 2 / 2 shapes/s" in text
    # 2 GPUs: the pretraining (8 s) and the 2 runs that wait for it on one, the 7 that need
    # not on both; 86 s of work in 44 s
    assert text.endswith("| **86 s** | **44 s** |")
    assert "| 1 GPU | 2 GPUs |" in text and "| 13 workers |" in text
    for seconds, words in (
        (40, "40 s"),
        (90, "1.5 min"),
        (600, "10 min"),
        (3.4 * 3600, "3.4 h"),
        (4.32e5, "120 h"),
    ):
        assert duration(seconds) == words


def test_the_rates_are_the_committed_runs_measurements() -> None:
    reports = ROOT / "reports"
    rates = measured_rates(reports)
    annotate = json.loads((reports / "data" / "annotate-external.json").read_text())
    render = json.loads((reports / "data" / "render-synthetic.json").read_text())
    timing = json.loads((reports / "timing.json").read_text())["models"]
    assert rates.trials_per_s["external"] == annotate["trials_per_s"]
    assert rates.view_s["synthetic"] == render["ms_per_view"] / 1000
    assert rates.predict_s["gpnet/pointnet2"] == timing["gpnet"]["median_ms"] / 1000
    assert (rates.grasps_per_view, rates.gpu_shapes_per_s) == (100.0, 3.1)  # the assumptions


def test_the_command_prints_the_paper_profiles_tables_and_names_a_missing_report(
    tmp_path: Path,
) -> None:
    params = ["--params", str(ROOT / "params.yaml")]
    out = CliRunner().invoke(
        app, ["bench", "scale", *params, "--reports-root", str(ROOT / "reports")]
    )
    assert out.exit_code == 0, out.output
    assert "| annotation | 25.6 M trials" in out.output and "| **GPU total** |" in out.output
    bad = CliRunner().invoke(app, ["bench", "scale", *params, "--reports-root", str(tmp_path)])
    assert bad.exit_code == 2 and "objects-synthetic.json" in bad.output
