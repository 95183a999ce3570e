"""The tables from hand-made metrics files: Tables I and II read the main runs only, the
Studies table lists every study run, the timing table names the sampling variants."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from l2g.params import load_config
from l2g.pipeline.studies import profile_runs
from l2g.report import sections as report_sections
from l2g.report import tables as report

ROOT = Path(__file__).resolve().parents[1]

KS = ("10", "30", "50", "100")


def metrics(model: str, success: float, seed: int = 0, **study) -> dict:
    """A metrics JSON of the evaluate stage's shape, every metric `success` at every k;
    `study`: the study fields (study, variant, m, nn, fraction, steps) of a study run."""
    at_k = {k: success for k in KS}
    blocks = ("sim_success", "rule_success", "rule_success_strict", "coverage", "coverage_strict")
    return {
        "model": model,
        "profile": "p",
        "test_set": "synthetic-test",
        "seed": seed,
        "views": 8,
        "views_per_object": 2,
        "views_without_grasps": 0,
        **{b: dict(at_k) for b in blocks},
        "counted_as_zero": {b: dict(at_k) for b in blocks},
        "random_candidate": {"success": 0.3, "views": 8},
        "grasps_per_view": {"mean": 3.0, "median": 2.0},
        "inference_ms": {"min": 10.0, "median": 20.0, "max": 30.0},
        **study,
    }


STUDY = {"steps": 400, "m": 100, "nn": 20}
RUNS = [
    metrics("l2g", 0.6, seed=0),
    metrics("l2g", 0.8, seed=1),
    metrics("gpnet", 0.5, m=100, nn=20),
    metrics("l2g", 0.9, study="reference", variant="full", **STUDY),
    metrics("l2g", 0.9, seed=1, study="reference", variant="full", **STUDY),
    metrics("l2g", 0.1, study="ablation", variant="fps", **STUDY),
    metrics("l2g", 0.2, study="robustness", variant="full", **{**STUDY, "m": 50}),
    metrics("l2g", 0.3, study="robustness", variant="full", **{**STUDY, "nn": 40}),
    metrics("gpnet", 0.05, study="fractions", fraction=0.25, steps=250, m=100, nn=20),
]


def test_tables_read_only_the_main_runs() -> None:
    rows = report.table_rows(RUNS)
    models = {(r["model"], r["metric"], r["k"]): r for r in rows if r["table"] == "Table I"}
    l2g = models[("l2g", "sim_success", 10)]
    assert l2g["mean"] == pytest.approx(0.7) and l2g["seeds"] == 2  # the two main seeds only
    assert models[("gpnet", "sim_success", 10)]["seeds"] == 1
    assert models[("l2g", "views_without_grasps", "")]["mean"] == 0.0
    assert models[("l2g", "grasps_per_view", "")]["mean"] == 3.0
    table = report.render_markdown(rows, RUNS, [], "p", "abc")
    assert "| views without a grasp | grasps kept per view |" in table
    assert "| 0 ± 0 | 3.0 ± 0.0 |" in table  # L2G's two seeds
    assert {r["table"] for r in rows} == {"Table I"}
    assert report.table_rows(RUNS[:3]) == rows


def test_a_calibrated_run_shows_its_threshold_and_the_authors_figures_beside() -> None:
    low = metrics("l2g", 0.6)
    low["score_min"] = 0.3
    authors = metrics("l2g", 0.9)
    authors["views_without_grasps"], authors["grasps_per_view"] = 5, {"mean": 1.0, "median": 0.0}
    low["authors_threshold"] = {"score_min": 0.5, **authors}
    runs = [low, metrics("gpnet", 0.5)]  # GPNet: at 0.5 itself, no separate block
    rows = {(r["model"], r["metric"], r["k"]): r for r in report.table_rows(runs)
            if r["table"] == "Table I"}  # fmt: skip
    assert rows[("l2g", "sim_success", 10)]["mean"] == pytest.approx(0.6)
    assert rows[("l2g", "sim_success_authors", 10)]["mean"] == pytest.approx(0.9)
    assert rows[("l2g", "views_without_grasps_authors", "")]["mean"] == 5
    assert rows[("l2g", "score_min", "")]["mean"] == 0.3
    assert rows[("gpnet", "sim_success_authors", 10)]["mean"] == pytest.approx(0.5)
    assert rows[("gpnet", "score_min", "")]["mean"] == 0.5
    text = report.render_markdown(report.table_rows(runs), runs, [], "p", "c")
    assert "At the authors' score threshold, 0.5" in text
    assert "| L2G | 60.0 | 60.0 | 60.0 | 60.0 |" in text and "| 0 | 3.0 | 0.30 |" in text
    assert "| L2G | 90.0 | 90.0 | 90.0 | 90.0 |" in text and "| 5 | 1.0 |" in text


def test_the_studies_table_lists_every_study_run() -> None:
    rows = report_sections.study_rows(RUNS)
    labels = list(dict.fromkeys(r["model"] for r in rows))
    assert labels == [
        "l2g (reference)",
        "l2g (fps)",
        "l2g (M 50)",
        "l2g (nn 40)",
        "gpnet (fraction 0.25)",
    ]
    assert all(r["table"] == "Studies" and r["metric"] == "sim_success" for r in rows)
    ref = next(r for r in rows if r["model"] == "l2g (reference)" and r["k"] == 10)
    assert ref["mean"] == pytest.approx(0.9) and ref["seeds"] == 2
    assert (
        report_sections.study_rows(RUNS[:3]) == [] and report_sections.study_lines(RUNS[:3]) == []
    )
    lines = "\n".join(report_sections.study_lines(RUNS))
    assert "## Studies" in lines
    assert "| reference | L2G | full | 100 | 20 | 1 | 400 | 90.0 ± 0.0 |" in lines
    # views without a grasp and grasps kept per view beside every row, then the seeds
    assert "| 90.0 ± 0.0 | 0 ± 0 | 3.0 ± 0.0 | 0.50 ± 0.00 | 2 |" in lines
    assert "| robustness | L2G | full | 50 | 20 | 1 | 400 | 20.0 |" in lines
    assert "| fractions | GPNet | full | - | - | 0.25 | 250 | 5.0 |" in lines  # no M, nn
    # without the reference run, the robustness label names both keys
    orphan = [m for m in RUNS if m.get("study") != "reference"]
    assert "l2g (M 50, nn 20)" in {r["model"] for r in report_sections.study_rows(orphan)}


TIMING = {
    "test_set": "synthetic-test",
    "clouds": 2,
    "device": "cpu",
    "torch_threads": 2,
    "warmup": 1,
    "models": {
        key: {"min_ms": ms, "median_ms": ms, "max_ms": ms, "grasps_per_cloud": 3.0, **fields}
        for key, ms, fields in (
            ("gpnet", 900.0, {"model": "gpnet", "variant": "full", "steps": 1000}),
            ("l2g.no_proj", 30.0, {"model": "l2g", "variant": "no_proj", "steps": 400}),
            ("l2g.fps", 20.0, {"model": "l2g", "variant": "fps", "steps": 400}),
            ("l2g", 10.0, {"model": "l2g", "variant": "full", "steps": 1000}),
            ("l2g_deco", 40.0, {}),  # a file written before the variants: the key says all
        )
    },
}


def test_the_timing_table_names_the_sampling_variants() -> None:
    assert report_sections.timing_order(TIMING["models"]) == [
        "l2g",
        "l2g.fps",
        "l2g.no_proj",
        "l2g_deco",
        "gpnet",
    ]
    lines = report_sections.timing_lines(TIMING)
    body = [
        line.split(" | ")[:2] for line in lines if line.startswith("| L2G") or "GPNet |" in line
    ]
    assert body[:5] == [
        ["| L2G", "1000"],
        ["| L2G (FPS)", "400"],
        ["| L2G (w/o proj)", "400"],
        ["| L2G+DeCo", "-"],
        ["| GPNet", "1000"],
    ]
    keys = {(r["model"], r["metric"]) for r in report_sections.timing_rows(TIMING)}
    assert ("l2g.fps", "inference_ms_max") in keys and ("gpnet", "inference_ms_min") in keys


def test_write_tables_puts_the_studies_beside_the_main_tables(tmp_path: Path) -> None:
    folder = tmp_path / "metrics"
    folder.mkdir()
    for i, m in enumerate(RUNS):
        (folder / f"run{i}-synthetic.json").write_text(json.dumps(m))
    (tmp_path / "train").mkdir()
    (tmp_path / "timing.json").write_text(json.dumps(TIMING))
    report.write_tables(report.read_results(tmp_path, "p"), tmp_path, "p", "c")
    with (tmp_path / "tables.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["table", "test_set", "model", "metric", "k", "mean", "std", "seeds"]
    keys = {(r["table"], r["model"], r["metric"], r["k"]) for r in rows}
    assert ("Table I", "l2g", "sim_success", "10") in keys
    assert ("Studies", "l2g (fps)", "sim_success", "10") in keys
    assert ("Timing", "l2g.fps", "inference_ms_max", "") in keys
    assert not any(r["table"] == "Table I" and "(" in r["model"] for r in rows)
    text = (tmp_path / "tables.md").read_text()
    assert text.index("## Table I") < text.index("## Studies") < text.index("## Time complexity")
    table_i = text[text.index("## Table I") : text.index("## Studies")]
    l2g = next(line for line in table_i.splitlines() if line.startswith("| L2G |"))
    assert l2g.startswith("| L2G | 70.0 ± 10.0 |")  # the main seeds, not the reference's 90


def test_a_report_reads_only_its_own_profiles_runs(tmp_path: Path) -> None:
    folder = tmp_path / "metrics"
    folder.mkdir()
    for i, m in enumerate(RUNS):
        (folder / f"run{i}-synthetic.json").write_text(json.dumps(m))
    other = {**metrics("l2g", 0.0, seed=2), "profile": "default"}
    (folder / "stale-synthetic.json").write_text(json.dumps(other))
    assert len(report.read_metrics(folder)) == len(RUNS) + 1
    mine = report.read_metrics(folder, "p")
    assert len(mine) == len(RUNS) and "stale-synthetic.json" not in {m["_file"] for m in mine}
    (tmp_path / "train").mkdir()
    (tmp_path / "train" / "l2g-0.json").write_text(json.dumps({"model": "l2g", "profile": "x"}))
    assert report.read_training(tmp_path / "train", "p") == []
    report.write_tables(report.read_results(tmp_path, "p"), tmp_path, "p", "c")
    text = (tmp_path / "tables.md").read_text()
    l2g = next(line for line in text.splitlines() if line.startswith("| L2G |"))
    assert l2g.startswith("| L2G | 70.0 ± 10.0 |")  # seeds 0 and 1, not the default's seed 2


def test_a_report_leaves_out_runs_its_profile_no_longer_defines(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    folder = tmp_path / "metrics"
    folder.mkdir()
    names = ["l2g-0", "l2g.m25-0", "l2g.m50-0", "scored.mine"]  # m50: a sweep since changed
    for name in names:
        run = {**metrics("l2g", 0.5), "run": name}
        (folder / f"{name}-synthetic.json").write_text(json.dumps(run))
    kept = report.read_metrics(folder, "p", runs={"l2g-0", "l2g.m25-0"})
    assert [m["run"] for m in kept] == ["l2g-0", "l2g.m25-0", "scored.mine"]
    assert "l2g.m50-0-synthetic.json" in capsys.readouterr().err
    assert len(report.read_metrics(folder, "p")) == len(names)  # no `runs`: every run


def test_the_profile_runs_are_its_stages_runs() -> None:
    cfg = load_config(ROOT / "params.yaml")
    runs = profile_runs(cfg)
    seed = cfg.train.seeds[0]
    assert {f"l2g-{seed}", f"gpnet_deco-{seed}", f"l2g.fps-{seed}"} <= runs
    assert {f"l2g.m{m}-{seed}" for m in cfg.studies.m} <= runs
    assert f"l2g.m{cfg.model.l2g.m}-{seed}" not in runs  # the sweep's centre is the reference


def test_headline_holds_the_main_runs_figures_only() -> None:
    """DVC's metrics: one figure a main model, its success@10 (%) on the procedural test
    set with views without a grasp counted as zero, the mean of its seeds; no study run, no
    external set."""
    external = {**metrics("l2g", 0.1), "test_set": "external-test"}
    empty = {**metrics("gpnet_deco", 0.0), "sim_success": dict.fromkeys(KS)}  # no grasp at all
    head = report.headline([*RUNS, external, empty])
    assert head == {"l2g": 70.0, "gpnet": 50.0, "gpnet_deco": 0.0}  # no grasp: counted as 0


def _calibrated(score_min: float, block_at: float | None) -> dict:
    """An L2G run evaluated at `score_min` (0.6 everywhere) with a second block at
    `block_at` (0.9 everywhere, 5 views without a grasp), or none."""
    run = metrics("l2g", 0.6)
    run["score_min"] = score_min
    if block_at is not None:
        second = metrics("l2g", 0.9)
        second["views_without_grasps"], second["grasps_per_view"] = 5, {"mean": 1.0, "median": 0}
        run["authors_threshold"] = {"score_min": block_at, **second}
    return run


def test_the_authors_threshold_block_at_a_profile_whose_score_min_is_025() -> None:
    """A profile with evaluate.score_min 0.25: L2G calibrated at 0.25, GPNet at 0.25 too.
    Metrics made before the fix carry no block, or one at 0.25: nothing of theirs is shown
    as the authors' 0.5, and the report says why; a block made at 0.5 is shown."""
    gpnet = metrics("gpnet", 0.5)
    gpnet["score_min"] = 0.25
    for l2g in (_calibrated(0.25, None), _calibrated(0.25, 0.25)):
        runs = [l2g, gpnet]
        rows = report.table_rows(runs)
        assert not any(r["metric"].endswith("_authors") and r["mean"] is not None for r in rows)
        text = report.render_markdown(rows, runs, [], "p", "c")
        assert "At the authors' score threshold, 0.5" not in text
        assert "Left out at the authors' score threshold, 0.5: L2G (evaluated at 0.25" in text
        assert "GPNet (evaluated at 0.25, with no figures at 0.5 in its metrics)" in text
    fixed = _calibrated(0.25, 0.5)
    gpnet_fixed = {**gpnet, "authors_threshold": {"score_min": 0.5, **metrics("gpnet", 0.5)}}
    runs = [fixed, gpnet_fixed]
    text = report.render_markdown(report.table_rows(runs), runs, [], "p", "c")
    block = text[text.index("At the authors' score threshold, 0.5") :]
    assert "| L2G | 90.0 | 90.0 | 90.0 | 90.0 |" in block and "| 5 | 1.0 |" in block
    assert "Left out at the authors'" not in text
    above = _calibrated(0.75, None)
    text = report.render_markdown(report.table_rows([above, gpnet_fixed]), [above, gpnet_fixed],
                                  [], "p", "c")  # fmt: skip
    assert "No figures at the authors' score threshold, 0.5, for L2G (its predictions were cut " \
           "at 0.75, above 0.5)" in text  # fmt: skip


def test_tables_and_claims_count_a_view_without_a_grasp_as_zero() -> None:
    """One definition: the first block of Table I is the mean over objects of each object's
    views counted as zero, the claims' estimate; with objects of unequal views the pooled
    per-view mean differs, and the table follows the claims."""
    from claims_data import entry

    from l2g.report.claims import PaperClaim, Runs, Term, check_paper_claim

    def run(model: str, per_object: dict) -> dict:
        out = metrics(model, 0.0)
        out["objects"] = {o: entry(v) for o, v in per_object.items()}
        for o, e in out["objects"].items():
            e["category"], e["mesh"] = "c", o
        return out

    l2g = run("l2g", {"a": [1.0, None, None], "b": [0.5], "c": [0.5, 0.5]})  # a: 2 empty views
    gpnet = run("gpnet", {"a": [0.0, 0.0, 0.0], "b": [0.25], "c": [0.0, 0.5]})
    rows = {(r["model"], r["metric"], r["k"]): r["mean"] for r in report.table_rows([l2g, gpnet])}
    assert rows[("l2g", "sim_success_zero", 10)] == pytest.approx((1 / 3 + 0.5 + 0.5) / 3)
    assert rows[("gpnet", "sim_success_zero", 10)] == pytest.approx((0 + 0.25 + 0.25) / 3)
    claim = PaperClaim("x", "L2G beats GPNet", "t", ks=(10,), terms=lambda k: (
        Term(1.0, Runs("l2g"), k=k), Term(-1.0, Runs("gpnet"), k=k)))  # fmt: skip
    (r,) = check_paper_claim(claim, [l2g, gpnet], n_boot=100)["per_k"]
    table = rows[("l2g", "sim_success_zero", 10)] - rows[("gpnet", "sim_success_zero", 10)]
    assert r["estimate"] == pytest.approx(table)
    head = report.headline([l2g, gpnet])  # DVC's metrics: the same definition, in percent
    assert head["l2g"] == pytest.approx(round(100 * (1 / 3 + 0.5 + 0.5) / 3, 1))
    text = report.render_markdown(report.table_rows([l2g, gpnet]), [l2g, gpnet], [], "p", "c")
    assert text.index("Views without a grasp counted as zero") < text.index("The authors' way")


def test_the_deco_control_has_its_own_row_after_the_trained_deco_model() -> None:
    runs = [metrics("l2g", 0.6), metrics("l2g_deco", 0.7), metrics("l2g_deco_scratch", 0.4)]
    text = report.render_markdown(report.table_rows(runs), runs, [], "p", "c")
    assert "| L2G+DeCo | 70.0 |" in text and "| L2G+DeCo, untrained (control) | 40.0 |" in text
    assert text.index("| L2G |") < text.index("| L2G+DeCo |")
    assert text.index("| L2G+DeCo |") < text.index("| L2G+DeCo, untrained (control) |")
