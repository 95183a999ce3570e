"""The paper's tables from the metrics files (reports/metrics/*.json, DESIGN.md "Contracts").

reports/tables.csv holds one row per (table, test_set, model, metric, k) with the mean, the
standard deviation over seeds and the number of seeds; reports/tables.md renders the same
numbers as percentages, shaped like the paper's Table I (procedural test set) and Table II
(external unseen set): simulation success@k, rule-based success@k and coverage@k, each
followed by the paper's own figures for reference (l2g.report.paper_figures, measured by the authors
on their data); the time-complexity table; DeCo's pretraining (reports/pretrain/deco.json);
the training runs. Those tables read the main runs only (study "main"); the runs of the
paper's studies (Fig. 4: the reference runs at the study budget, the sampling ablation, the M /
nn sweeps, the training fractions) are listed in the Studies table, one row per run and k.
"""

from __future__ import annotations

import csv
import io
import json
import sys
from collections import defaultdict
from collections.abc import Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from l2g.config import AUTHORS_SCORE_MIN
from l2g.io import write_text
from l2g.report import paper_figures
from l2g.report.claims import study_of
from l2g.report.claims_md import claims_markdown, order_line, rules_commit
from l2g.report.common import (
    BLOCKS,
    TABLES,
    VARIANT_SOURCES,
    at_authors,
    authors_missing,
    count_text,
    mean_std,
    model_order,
    pct_text,
    set_titles,
    tables,
    variant_block,
    view_counts,
    zero_value,
)
from l2g.report.names import MODEL_NAMES
from l2g.report.paper_claims import all_claims
from l2g.report.sections import (
    paper_lines,
    pretrain_lines,
    study_lines,
    study_rows,
    timing_lines,
    timing_rows,
    training_lines,
)

RANDOM = "random candidates"


def main_runs(metrics: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The metrics of the main runs (study "main"), the only ones Tables I and II read."""
    return [m for m in metrics if study_of(m) == "main"]


def _json_files(folder: Path) -> Iterator[tuple[Path, dict[str, Any]]]:
    """(path, content) of every JSON file in folder, by name; a broken file is an error
    naming it."""
    for path in sorted(Path(folder).glob("*.json")):
        try:
            yield path, json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: not valid JSON ({err})") from None


def read_metrics(
    folder: Path, profile: str | None = None, runs: Collection[str] | None = None
) -> list[dict[str, Any]]:
    """Every metrics JSON in folder, sorted by file name; a broken file is an error naming it.
    With `profile`, only the runs that profile made (a file's "profile" field): a report never
    mixes another profile's runs into its tables and claims. With `runs`, only those runs
    (a file's "run" field) and the methods `l2g-exp score` scored ("scored.NAME"): a file
    that no stage of the profile writes any more (a study setting since changed) is left
    out, and named on stderr."""
    out, left = [], []
    for path, data in _json_files(folder):
        if "test_set" not in data or "model" not in data:
            raise ValueError(f"{path}: not a metrics file (no test_set / model)")
        if profile is not None and data.get("profile") != profile:
            continue
        run = str(data.get("run", ""))
        if runs is not None and run not in runs and not run.startswith("scored."):
            left.append(path.name)
            continue
        out.append({**data, "_file": path.name})
    if left:
        print(f"report: left out {len(left)} metrics files of runs the profile no longer "
              f"defines: {', '.join(left)}", file=sys.stderr)  # fmt: skip
    return out


def read_training(folder: Path, profile: str | None = None) -> list[dict[str, Any]]:
    """Every training report in folder (reports/train/*.json), of `profile`'s runs only when
    given; a broken file is an error naming it."""
    return [d for _, d in _json_files(folder) if profile is None or d.get("profile") == profile]


@dataclass(frozen=True)
class Results:
    """What a report is written from: a profile's metrics and training reports, DeCo's
    pretraining report and the timing study (None where not there)."""

    metrics: list[dict[str, Any]]
    training: list[dict[str, Any]]
    pretraining: dict[str, Any] | None = None
    timing: dict[str, Any] | None = None


def read_results(
    reports_root: Path, profile: str | None, runs: Collection[str] | None = None
) -> Results:
    """The Results under reports_root (metrics/, train/, pretrain/deco.json, timing.json),
    each file read once; `profile` and `runs` as in read_metrics."""
    root = Path(reports_root)

    def optional(path: Path) -> dict[str, Any] | None:
        return json.loads(path.read_text()) if path.is_file() else None

    return Results(
        read_metrics(root / "metrics", profile, runs),
        read_training(root / "train", profile),
        optional(root / "pretrain" / "deco.json"),
        optional(root / "timing.json"),
    )


HEADLINE_SET, HEADLINE_K = "synthetic-test", "10"  # Table I's set and first column


def headline(metrics: Sequence[dict[str, Any]]) -> dict[str, float | None]:
    """The figures DVC tracks as metrics (reports/headline.json, what `dvc metrics show` and
    `dvc exp show` print, one column a model): per main model (or scored method), its
    simulation success@10 in percent on the procedural test set with a view without a grasp
    counted as zero (DEFINITION, Table I's first block and the claims' statistic), the mean
    over seeds; None where a run has no figure.
    The rest (the external set, every k, coverage, empty views, the authors' threshold,
    timing) is in tables.csv and reports/metrics/."""
    main = [m for m in main_runs(metrics) if m["test_set"] == HEADLINE_SET]
    out: dict[str, float | None] = {}
    for model in model_order({m["model"] for m in main}):
        runs = [m for m in main if m["model"] == model]
        value = mean_std([zero_value(r, "sim_success", HEADLINE_K) for r in runs])[0]
        out[model] = None if value is None else round(100 * value, 1)
    return out


def table_rows(metrics: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The long-format rows of Tables I and II in tables.csv (the main runs), including the
    random-candidate baseline."""
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for m in main_runs(metrics):
        groups[(m["test_set"], m["model"])].append(m)
    rows = []
    for table, test_set, _ in TABLES:
        baseline: list[float | None] = []
        for (ts, model), runs in sorted(groups.items()):
            if ts != test_set:
                continue
            ks = sorted({k for r in runs for k in r["sim_success"]}, key=int)
            for variant, source in VARIANT_SOURCES:
                blocks = [variant_block(r, source) for r in runs]
                for metric in ("sim_success", "rule_success", "coverage") + (
                    "rule_success_strict",
                    "coverage_strict",
                ):
                    for k in ks:
                        if source == "counted_as_zero":  # the claims' definition, per object
                            vals = [zero_value(r, metric, k) for r in runs]
                        elif any(b is None for b in blocks):  # not every seed at 0.5: none
                            vals = []
                        else:
                            vals = [b.get(metric, {}).get(k) for b in blocks]
                        mean, std, n = mean_std(vals)
                        rows.append(
                            {
                                "table": table,
                                "test_set": test_set,
                                "model": model,
                                "metric": metric + variant,
                                "k": int(k),
                                "mean": mean,
                                "std": std,
                                "seeds": n,
                            }
                        )
            for metric, values in view_counts(runs).items():
                mean, std, n = mean_std([] if None in values else values)
                rows.append({"table": table, "test_set": test_set, "model": model,
                             "metric": metric, "k": "", "mean": mean, "std": std,
                             "seeds": n})  # fmt: skip
            baseline += [r["random_candidate"]["success"] for r in runs[:1]]
        if baseline:
            mean, _, _ = mean_std(baseline)
            rows.append(
                {
                    "table": table,
                    "test_set": test_set,
                    "model": RANDOM,
                    "metric": "sim_success",
                    "k": "",
                    "mean": mean,
                    "std": 0.0,
                    "seeds": 1,
                }
            )
    return rows


def render_markdown(
    rows: Sequence[dict[str, Any]],
    metrics: Sequence[dict[str, Any]],
    training: Sequence[dict[str, Any]],
    profile: str,
    commit: str,
    pretraining: dict[str, Any] | None = None,
    timing: dict[str, Any] | None = None,
    titles: Mapping[str, str] | None = None,
) -> str:
    """reports/tables.md from the long-format rows (timing: reports/timing.json; titles: the
    imported sets', report_common.set_titles). (~95 lines:
    Tables I and II as they print, a header, a row per model and variant; the other sections
    are report_sections' functions.)"""
    index = {(r["table"], r["model"], r["metric"], str(r["k"])): r for r in rows}
    lines = [
        "# Results",
        "",
        f"Profile `{profile}`, commit `{commit}`. Written by the `report` stage from "
        "reports/metrics/*.json; the same numbers are in reports/tables.csv. Percentages; "
        "mean ± std over seeds where there are several. Top-k% of n ranked grasps is "
        "max(1, int(k n)). " + DEFINITION + " Each table shows that first; then the authors' "
        "way (views without a grasp left out, so that a model that proposes nothing on a view "
        "is not scored there), the authors' strict rule variant and the figures at the "
        "authors' score threshold. Rule-based metrics take the two finger orders as one grasp. "
        "The random-candidate row is the success rate of the annotated candidates with both "
        "contacts visible in the view, at every k.",
        "",
    ]
    for table, test_set, title in tables(titles):
        models = model_order(
            {r["model"] for r in rows if r["table"] == table and r["model"] != RANDOM}
        )
        if not models:
            continue
        ks = sorted({int(r["k"]) for r in rows if r["table"] == table and r["k"] != ""})
        runs = [m for m in main_runs(metrics) if m["test_set"] == test_set]
        views = runs[0]["views"] if runs else 0
        per_object = runs[0].get("views_per_object", 0) if runs else 0
        which = f"the first {per_object} of each object" if per_object else "all views"
        lines += [f"## {table}: {title}", "", f"{views} test views, {which}."]
        at_half = [m for m in models
                   if (index.get((table, m, "sim_success_authors", "10")) or {}).get("mean")
                   is not None]  # fmt: skip
        for suffix, caption in (
            (
                "_zero",
                "Views without a grasp counted as zero (the definition above), at each model's "
                'score threshold (column "score ≥"): L2G\'s calibrated on the validation '
                "views; GPNet also thresholds inside its inference (model.gpnet.score_min, the "
                "authors' 0.5).",
            ),
            ("", "The authors' way: views without a grasp left out."),
            (
                "_strict",
                "Authors' strict rule variant (finger orders distinct), views without "
                "a grasp left out.",
            ),  # fmt: skip
            (
                "_authors",
                f"At the authors' score threshold, {AUTHORS_SCORE_MIN:g}: the same predictions "
                "cut there (views without a grasp left out).",
            ),
        ):
            shown = at_half if suffix == "_authors" else models
            if suffix == "_authors":
                lines += authors_note(runs, models, at_half)
                if not shown:
                    continue
            header = ["model"]
            for _, name in BLOCKS:
                header += [f"{name.split('@')[0]} @{k}" for k in ks]
            header += ["views without a grasp", "grasps kept per view"]
            header += ["score ≥"] if suffix == "_zero" else []
            lines += ["", caption]
            lines += ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
            for model in shown:
                cells = [MODEL_NAMES.get(model, model)]
                for metric, _ in BLOCKS:
                    name = metric
                    if suffix == "_strict":
                        name = metric if metric == "sim_success" else f"{metric}_strict"
                    elif suffix in ("_zero", "_authors"):
                        name = f"{metric}{suffix}"
                    for k in ks:
                        r = index.get((table, model, name, str(k)))
                        cells.append(pct_text(r["mean"], r["std"], r["seeds"]) if r else "-")
                counts = (("views_without_grasps", 0), ("grasps_per_view", 1))
                if suffix == "_authors":
                    counts = tuple((f"{m}_authors", d) for m, d in counts)
                elif suffix == "_zero":
                    counts += (("score_min", 2),)
                for metric, digits in counts:
                    r = index.get((table, model, metric, ""))
                    cells.append(count_text(r["mean"], r["std"], r["seeds"], digits) if r else "-")
                lines.append("| " + " | ".join(cells) + " |")
            base = index.get((table, RANDOM, "sim_success", ""))
            if base and suffix == "_zero":
                cells = [RANDOM] + [pct_text(base["mean"], 0.0, 1)] * len(ks)
                cells += ["-"] * (2 * len(ks) + 3)
                lines.append("| " + " | ".join(cells) + " |")
        without = [
            f"{MODEL_NAMES.get(m['model'], m['model'])} s{m['seed']}: {m['views_without_grasps']}"
            for m in runs
        ]
        lines += ["", "Views without grasps: " + ", ".join(without) + ".", ""]
        lines += paper_lines(
            paper_figures.TABLE_I if table == "Table I" else paper_figures.TABLE_II
        )
    lines += study_lines(metrics, titles)
    lines += timing_lines(timing)
    lines += pretrain_lines(pretraining)
    lines += training_lines(training)
    return "\n".join(lines) + "\n"


DEFINITION = (
    "Success (and coverage) @k of a model on a test set, as the claims (reports/claims.md) "
    "read it: the mean over the test objects of each object's mean over its views of the "
    "share of its top-k% grasps that succeed, a view without a grasp counting as 0."
)


def authors_note(
    runs: Sequence[dict[str, Any]], models: Sequence[str], shown: Sequence[str]
) -> list[str]:
    """The line before the authors'-threshold block: the models left out of it and why, or
    why the block is left out."""
    missing = [m for m in models if m not in shown]
    if not missing:
        return []
    why = []
    for model in missing:
        reasons = sorted({authors_missing(r) for r in runs if r["model"] == model
                          and at_authors(r) is None} or {"not every seed has them"})  # fmt: skip
        why.append(f"{MODEL_NAMES.get(model, model)} ({'; '.join(reasons)})")
    head = (
        f"No figures at the authors' score threshold, {AUTHORS_SCORE_MIN:g}, for "
        if shown
        else f"Left out at the authors' score threshold, {AUTHORS_SCORE_MIN:g}: "
    )
    return ["", head + ", ".join(why) + "."]  # fmt: skip


def write_tables(
    results: Results,
    out_dir: Path,
    profile: str,
    commit: str,
    titles: Mapping[str, str] | None = None,
) -> list[dict[str, Any]]:
    """Write out_dir/tables.csv and tables.md; returns the CSV rows."""
    metrics, timing = results.metrics, results.timing
    training = list(results.training)
    rank = {m: i for i, m in enumerate(model_order({t["model"] for t in training}))}
    training.sort(key=lambda t: (rank[t["model"]], t["seed"]))
    rows = table_rows(metrics) + study_rows(metrics) + timing_rows(timing)
    buf = io.StringIO()
    fields = ["table", "test_set", "model", "metric", "k", "mean", "std", "seeds"]
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({**r, "mean": _num(r["mean"]), "std": _num(r["std"])})
    write_text(Path(out_dir) / "tables.csv", buf.getvalue())
    write_text(
        Path(out_dir) / "tables.md",
        render_markdown(
            rows, metrics, training, profile, commit, results.pretraining, timing, titles
        ),
    )
    return rows


def _num(x: float | None) -> str:
    return "" if x is None else f"{x:.6f}"


def write_claims(
    metrics: Sequence[dict[str, Any]],
    timing: dict[str, Any] | None,
    out_dir: Path,
    profile: str,
    commit: str,
    titles: Mapping[str, str] | None = None,
    root: Path | None = None,
) -> list[dict[str, Any]]:
    """reports/claims.md: the paper's claims against these metrics (l2g.report.claims); titles:
    the imported sets' (report_common.set_titles); root: the repository, whose history says
    whether the rules' commit came before the metrics' (the work folder by default)."""
    rows = all_claims(metrics, timing)
    imported = "external" in (titles or {})
    root = Path(root) if root is not None else Path.cwd()
    order = order_line(root, rules_commit(root), (str(m.get("commit", "")) for m in metrics))
    text = claims_markdown(rows, profile, commit, imported, order)
    write_text(Path(out_dir) / "claims.md", text)
    return rows


QUALITATIVE = ("gpnet", "l2g")  # the paper's Fig. 5 compares GPNet and L2G


def write_figures(
    metrics: Sequence[dict[str, Any]],
    data_root: Path,
    out_dir: Path,
    ks: Sequence[int] = (10, 30, 50, 100),
) -> list[Path]:
    """reports/figures/*.png: the success-coverage curve of each test set and the qualitative
    figure (the paper's Fig. 5: GPNet and L2G on five objects of the external set, first
    view, at every k) with the same scene as reports/recordings/qualitative-external.rrd,
    both from the main runs; the paper's Fig. 4 from the study runs, each plot whose runs
    exist (l2g.report.figures.study_figures: ablation.png, sweep-m.png, sweep-nn.png,
    fractions.png)."""
    from l2g.report.figures import (
        qualitative_figure,
        qualitative_objects,
        qualitative_rows,
        study_figures,
        success_coverage_figure,
    )
    from l2g.tracking.recording import record_predictions

    folder = Path(out_dir) / "figures"
    written = []
    main = main_runs(metrics)
    for table, test_set, title in tables(set_titles(Path(data_root))):
        runs = [m for m in main if m["test_set"] == test_set]
        if runs:
            name = test_set.split("-")[0]
            path = folder / f"success_coverage-{name}.png"
            written.append(success_coverage_figure(runs, path, ks, f"{table}: {title}"))
    written += study_figures(metrics, folder, ks)
    seeds = {m["model"]: min(r["seed"] for r in main if r["model"] == m["model"])
             for m in main if m["model"] in QUALITATIVE}  # fmt: skip
    if set(seeds) == set(QUALITATIVE):
        objects = qualitative_objects(Path(data_root), "external")
        runs = {model: f"{model}-{seeds[model]}" for model in QUALITATIVE}
        rows = qualitative_rows(Path(data_root), runs, "external", objects)
        written.append(
            qualitative_figure(rows, QUALITATIVE, folder / "qualitative-external.png", ks)
        )
        views = [
            {"name": f"{MODEL_NAMES[model]}: {row['name']}", "points": row["points"],
             **pred}
            for row in rows for model in QUALITATIVE
            if (pred := row["predictions"].get(model)) is not None
        ]  # fmt: skip
        if views:
            record_predictions(Path(out_dir) / "recordings" / "qualitative-external.rrd", views, ks)
    return written
