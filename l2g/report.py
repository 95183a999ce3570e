"""The paper's tables from the metrics files (reports/metrics/*.json, DESIGN.md "Contracts").

reports/tables.csv holds one row per (table, test_set, model, metric, k) with the mean, the
standard deviation over seeds and the number of seeds; reports/tables.md renders the same
numbers as percentages, shaped like the paper's Table I (procedural test set) and Table II
(external unseen set): simulation success@k, rule-based success@k and coverage@k, each
followed by the paper's own figures for reference (l2g.paper_figures, measured by the authors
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
from collections.abc import Collection, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from l2g import paper_figures
from l2g.claims import STUDIES, SWEPT, all_claims, claims_markdown, study_of, sweep_defaults
from l2g.config import MODELS
from l2g.io import write_text
from l2g.names import MODEL_NAMES, ORDER, VARIANT_NAMES, model_name

RANDOM = "random candidates"


def main_runs(metrics: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The metrics of the main runs (study "main"), the only ones Tables I and II read."""
    return [m for m in metrics if study_of(m) == "main"]


def _model_order(models: set[str]) -> list[str]:
    return sorted(models, key=lambda m: (ORDER.index(m) if m in ORDER else len(ORDER), m))


TABLES = (
    ("Table I", "synthetic-test", "procedural test set (ShapeNetSem-8-like, held-out objects)"),
    ("Table II", "external", "external unseen set (pybullet_data meshes in resting poses)"),
)
BLOCKS = (
    ("sim_success", "simulation success@k"),
    ("rule_success", "rule-based success@k"),
    ("coverage", "coverage@k"),
)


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


HEADLINE = (("sim_success", "success"), ("coverage", "coverage"))  # block, name in headline


def headline(metrics: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The figures DVC tracks as metrics (reports/headline.json, what `dvc metrics show` and
    `dvc exp show` print): per test set (synthetic, external) and main model, the mean over
    seeds of simulation success@k and coverage@k at each k, views without a grasp
    (`empty_views`), grasps kept per view, the median inference ms, the score threshold
    (`score_min`: L2G's calibrated) and success@10 and empty views at the authors' 0.5
    (`..._authors`). Per-object and per-view figures stay in reports/metrics/."""
    out: dict[str, Any] = {}
    main = main_runs(metrics)
    for test_set in sorted({m["test_set"] for m in main}, key=lambda t: t != "synthetic-test"):
        for model in _model_order({m["model"] for m in main if m["test_set"] == test_set}):
            runs = [m for m in main if m["model"] == model and m["test_set"] == test_set]
            row: dict[str, Any] = {}
            for block, name in HEADLINE:
                for k in runs[0][block]:
                    row[f"{name}@{k}"] = _stat([r[block].get(k) for r in runs])[0]
            row["empty_views"] = _stat([r["views_without_grasps"] for r in runs])[0]
            row["score_min"] = _stat([r.get("score_min", 0.5) for r in runs])[0]
            authors = [_block(r, "authors_threshold") for r in runs]
            row["success@10_authors"] = _stat([a["sim_success"].get("10") for a in authors])[0]
            row["empty_views_authors"] = _stat([a["views_without_grasps"] for a in authors])[0]
            row["grasps_per_view"] = _stat([r["grasps_per_view"]["mean"] for r in runs])[0]
            row["ms"] = _stat([(r["inference_ms"] or {}).get("median") for r in runs])[0]
            short = test_set.removesuffix("-test")
            out.setdefault(short, {})[model] = {
                k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()
            }
    return out


def _stat(values: Sequence[float | None]) -> tuple[float | None, float | None, int]:
    vals = [v for v in values if v is not None]
    if not vals:
        return None, None, 0
    return float(np.mean(vals)), float(np.std(vals)) if len(vals) > 1 else 0.0, len(vals)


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
                for metric in ("sim_success", "rule_success", "coverage") + (
                    "rule_success_strict",
                    "coverage_strict",
                ):
                    for k in ks:
                        vals = [_block(r, source).get(metric, {}).get(k) for r in runs]
                        mean, std, n = _stat(vals)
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
            for metric, values in _view_counts(runs).items():
                mean, std, n = _stat(values)
                rows.append({"table": table, "test_set": test_set, "model": model,
                             "metric": metric, "k": "", "mean": mean, "std": std,
                             "seeds": n})  # fmt: skip
            baseline += [r["random_candidate"]["success"] for r in runs[:1]]
        if baseline:
            mean, _, _ = _stat(baseline)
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


# The tables' variants: metric suffix -> where in a metrics JSON its figures are.
VARIANT_SOURCES = (("", None), ("_zero", "counted_as_zero"), ("_authors", "authors_threshold"))


def _block(run: dict[str, Any], source: str | None) -> dict[str, Any]:
    """A run's figures for one variant. A run evaluated at the authors' threshold itself
    (GPNet, or an L2G model whose calibrated threshold is 0.5) has no separate block."""
    if source is None:
        return run
    if source == "authors_threshold":
        return run.get(source) or run
    return run[source]


def _view_counts(runs: Sequence[dict[str, Any]]) -> dict[str, list[float]]:
    """Per run: its views without a grasp (after the score filter) and the grasps it keeps
    per view (mean over views), the two figures beside each row of the tables, the same at
    the authors' threshold, and the score threshold the run was evaluated at."""
    authors = [_block(r, "authors_threshold") for r in runs]
    return {
        "views_without_grasps": [float(r["views_without_grasps"]) for r in runs],
        "grasps_per_view": [float(r["grasps_per_view"]["mean"]) for r in runs],
        "views_without_grasps_authors": [float(a["views_without_grasps"]) for a in authors],
        "grasps_per_view_authors": [float(a["grasps_per_view"]["mean"]) for a in authors],
        "score_min": [float(r.get("score_min", 0.5)) for r in runs],
    }


def _count(mean: float | None, std: float | None, seeds: int, digits: int = 1) -> str:
    if mean is None:
        return "-"
    text = f"{mean:.{digits}f}"
    return f"{text} ± {std:.{digits}f}" if seeds > 1 else text


def _pct(mean: float | None, std: float | None, seeds: int) -> str:
    if mean is None:
        return "-"
    text = f"{100 * mean:.1f}"
    return f"{text} ± {100 * std:.1f}" if seeds > 1 else text


def render_markdown(
    rows: Sequence[dict[str, Any]],
    metrics: Sequence[dict[str, Any]],
    training: Sequence[dict[str, Any]],
    profile: str,
    commit: str,
    pretraining: dict[str, Any] | None = None,
    timing: dict[str, Any] | None = None,
) -> str:
    """reports/tables.md from the long-format rows (timing: reports/timing.json)."""
    index = {(r["table"], r["model"], r["metric"], str(r["k"])): r for r in rows}
    lines = [
        "# Results",
        "",
        f"Profile `{profile}`, commit `{commit}`. Written by the `report` stage from "
        "reports/metrics/*.json; the same numbers are in reports/tables.csv. Percentages; "
        "mean ± std over seeds where there are several. Top-k% of n ranked grasps is "
        "max(1, int(k n)). Rule-based metrics take the two finger orders as one grasp; the "
        "authors' strict variant and the averages with grasp-less views counted as zero "
        "follow each table. The random-candidate row is the success rate of the annotated "
        "candidates with both contacts visible in the view, at every k.",
        "",
    ]
    for table, test_set, title in TABLES:
        models = _model_order(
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
        for suffix, caption in (
            (
                "",
                "At each model's score threshold (column \"score ≥\"): L2G's calibrated on "
                "the validation views, GPNet's the authors' 0.5.",
            ),
            ("_strict", "Authors' strict rule variant (finger orders distinct)."),
            ("_zero", "Views without grasps counted as zero."),
            (
                "_authors",
                "At the authors' score threshold, 0.5, for every model: the same "
                "predictions cut higher (views without a grasp left out).",
            ),
        ):
            header = ["model"]
            for _, name in BLOCKS:
                header += [f"{name.split('@')[0]} @{k}" for k in ks]
            header += ["views without a grasp", "grasps kept per view"]
            header += ["score ≥"] if suffix == "" else []
            lines += ["", caption]
            lines += ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
            for model in models:
                cells = [MODEL_NAMES.get(model, model)]
                for metric, _ in BLOCKS:
                    name = metric
                    if suffix == "_strict":
                        name = metric if metric == "sim_success" else f"{metric}_strict"
                    elif suffix in ("_zero", "_authors"):
                        name = f"{metric}{suffix}"
                    for k in ks:
                        r = index.get((table, model, name, str(k)))
                        cells.append(_pct(r["mean"], r["std"], r["seeds"]) if r else "-")
                counts = (("views_without_grasps", 0), ("grasps_per_view", 1))
                if suffix == "_authors":
                    counts = tuple((f"{m}_authors", d) for m, d in counts)
                elif suffix == "":
                    counts += (("score_min", 2),)
                for metric, digits in counts:
                    r = index.get((table, model, metric, ""))
                    cells.append(_count(r["mean"], r["std"], r["seeds"], digits) if r else "-")
                lines.append("| " + " | ".join(cells) + " |")
            base = index.get((table, RANDOM, "sim_success", ""))
            if base and suffix == "":
                cells = [RANDOM] + [_pct(base["mean"], 0.0, 1)] * len(ks)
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
    lines += study_lines(metrics)
    lines += timing_lines(timing)
    lines += pretrain_lines(pretraining)
    lines += training_lines(training)
    return "\n".join(lines) + "\n"


STUDY_FIELDS = ("study", "test_set", "model", "variant", "m", "nn", "fraction", "steps")


def _rank(value: Any, order: Sequence[Any]) -> int:
    return order.index(value) if value in order else len(order)


def study_groups(
    metrics: Sequence[dict[str, Any]],
) -> list[tuple[dict[str, Any], list[dict[str, Any]]]]:
    """The study runs (every study but "main"), one (fields, runs) per run with its seeds
    together: fields are STUDY_FIELDS (m and nn None for GPNet models, which do not use
    them; steps None when a file does not say), in the order of STUDIES, then model,
    variant, m, nn and fraction."""
    groups: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for m in metrics:
        if study_of(m) == "main":
            continue
        l2g_net = MODELS.get(m["model"], ("l2g",))[0] == "l2g"
        key = (study_of(m), m["test_set"], m["model"], m.get("variant", "full"),
               m.get("m") if l2g_net else None, m.get("nn") if l2g_net else None,
               float(m.get("fraction", 1.0)), m.get("steps"))  # fmt: skip
        groups[key].append(m)

    def order(fields: dict[str, Any]) -> tuple:
        return (
            _rank(fields["study"], STUDIES),
            fields["test_set"],
            _rank(fields["model"], ORDER),
            fields["model"],
            _rank(fields["variant"], tuple(VARIANT_NAMES)),
            *(fields[k] or 0 for k in ("m", "nn", "fraction", "steps")),
        )

    out = [(dict(zip(STUDY_FIELDS, key, strict=True)), runs) for key, runs in groups.items()]
    return sorted(out, key=lambda group: order(group[0]))


def study_label(fields: dict[str, Any], defaults: dict[str, int] | None) -> str:
    """A study run's name in the model column of tables.csv: "l2g (reference)", "l2g (fps)",
    "l2g (M 50)" (the swept key: the one off the model's reference, `defaults`; both without
    one), "gpnet (fraction 0.25)"."""
    what = [fields["variant"]] if fields["variant"] != "full" else []
    if fields["study"] == "robustness":
        changed = [k for k in SWEPT if defaults is None or fields[k] != defaults[k]]
        what += [f"{SWEPT[k]} {fields[k]}" for k in changed or SWEPT]
    what += [f"fraction {fields['fraction']:g}"] if fields["fraction"] != 1.0 else []
    return f"{fields['model']} ({', '.join(what or [fields['study']])})"


def _defaults(metrics: Sequence[dict[str, Any]], model: str, test_set: str) -> dict | None:
    try:
        return sweep_defaults(metrics, model, test_set)
    except LookupError:
        return None


def _ks(runs: Sequence[dict[str, Any]]) -> list[str]:
    return sorted({k for r in runs for k in r["sim_success"]}, key=int)


def study_rows(metrics: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The Studies table's long-format rows of tables.csv: each study run's simulation
    success@k over its seeds, the run named by `study_label` in the model column."""
    rows = []
    for fields, runs in study_groups(metrics):
        defaults = _defaults(metrics, fields["model"], fields["test_set"])
        label = study_label(fields, defaults)
        for k in _ks(runs):
            mean, std, n = _stat([r["sim_success"].get(k) for r in runs])
            rows.append({"table": "Studies", "test_set": fields["test_set"], "model": label,
                         "metric": "sim_success", "k": int(k), "mean": mean, "std": std,
                         "seeds": n})  # fmt: skip
    return rows


def study_lines(metrics: Sequence[dict[str, Any]]) -> list[str]:
    """The Studies section of tables.md: every study run's fields and simulation success@k."""
    groups = study_groups(metrics)
    if not groups:
        return []
    lines = [
        "## Studies: the runs of the paper's Fig. 4",
        "",
        "Simulation success@k of every study run. The reference runs are L2G and L2G+DeCo "
        "with the main runs' settings (default M and nn) trained for the study budget: the "
        "point the sampling ablation and the M / nn sweeps compare with, at the same budget. "
        "Every study run anneals its lr within its own steps, and each L2G run is evaluated "
        "at its own score threshold, calibrated on the validation views (score ≥). "
        "Fraction 1 of the fractions study is the main runs (Table I); each fraction is "
        "trained for that fraction of the main runs' steps, at least the study budget (the "
        "steps column). M and nn do not apply to GPNet. Plots: reports/figures/ablation.png, "
        "sweep-m.png, sweep-nn.png, fractions.png; the claims they bear on: "
        "reports/claims.md.",
    ]
    for _, test_set, title in TABLES:
        rows = [(f, runs) for f, runs in groups if f["test_set"] == test_set]
        if not rows:
            continue
        ks = sorted({int(k) for _, runs in rows for k in _ks(runs)})
        header = ["study", "model", "variant", "M", "nn", "fraction", "steps"]
        header += [f"simulation success @{k}" for k in ks]
        header += ["views without a grasp", "grasps kept per view", "score ≥", "seeds"]
        lines += ["", f"On the {title}.", ""]
        lines += ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
        for f, runs in rows:
            cells = [f["study"], MODEL_NAMES.get(f["model"], f["model"]),
                     VARIANT_NAMES.get(f["variant"], f["variant"])]  # fmt: skip
            cells += ["-" if f[key] is None else str(f[key]) for key in ("m", "nn")]
            cells += [f"{f['fraction']:g}", "-" if f["steps"] is None else str(f["steps"])]
            for k in ks:
                cells.append(_pct(*_stat([r["sim_success"].get(str(k)) for r in runs])))
            counts = _view_counts(runs)
            cells.append(_count(*_stat(counts["views_without_grasps"]), digits=0))
            cells.append(_count(*_stat(counts["grasps_per_view"])))
            cells.append(_count(*_stat(counts["score_min"]), digits=2))
            lines.append("| " + " | ".join(cells + [str(len(runs))]) + " |")
    return lines + [""]


def paper_lines(ref: dict[str, Any]) -> list[str]:
    """The paper's figures for a table, labelled as the authors' measurements on their data."""
    ks = paper_figures.KS
    header = ["paper's method (our model)"]
    for _, name in BLOCKS:
        header += [f"{name.split('@')[0]} @{k}" for k in ks]
    lines = [
        f"For reference, {ref['source']}: measured by the authors on their data, not by this "
        "suite.",
        "",
        "| " + " | ".join(header) + " |",
        "|---" * len(header) + "|",
    ]
    for method, (model, *blocks) in ref["rows"].items():
        cells = [f"{method} ({model})"] + [f"{v:.1f}" for block in blocks for v in block]
        lines.append("| " + " | ".join(cells) + " |")
    return lines + [""]


def pretrain_lines(pretraining: dict[str, Any] | None) -> list[str]:
    """DeCo's pretext tasks on held-out corpus shapes, before and after pretraining."""
    if not pretraining:
        return []
    before, after = pretraining["before"], pretraining["after"]
    kinds = ", ".join(f"{k} {n}" for k, n in pretraining["corpus_kinds"].items())
    return [
        "## DeCo pretraining",
        "",
        f"{pretraining['shapes']} corpus shapes ({kinds}), {pretraining['points']} points, "
        f"{pretraining['steps']} steps of {pretraining['batch_size']} shapes "
        f"({pretraining['seconds']:.0f} s); metrics on {pretraining['val_shapes']} held-out "
        "corpus shapes. Denoising: mean squared error to the clean points (normalised units) "
        "against the added noise's own; contrast: share of augmented views whose nearest other "
        "view shows the same shape, against chance.",
        "",
        "| | denoised error | noise's own error | ratio | view match | chance |",
        "|---|---|---|---|---|---|",
        *(
            f"| {when} | {m['denoise']:.5f} | {m['noise']:.5f} | {m['denoise_ratio']:.3f} | "
            f"{100 * m['view_match']:.1f}% | {100 * m['chance']:.1f}% |"
            for when, m in (("untrained", before), ("pretrained", after))
        ),
        "",
    ]


def timing_order(models: dict[str, Any]) -> list[str]:
    """The timing study's entries (keys "l2g", "l2g.fps" ...; each says its "model" and
    "variant", older files only by the key) in the tables' model order, variants after."""
    return sorted(
        models,
        key=lambda key: (
            _rank(models[key].get("model", key), ORDER),
            _rank(models[key].get("variant", "full"), tuple(VARIANT_NAMES)),
            key,
        ),
    )


def timing_rows(timing: dict[str, Any] | None) -> list[dict[str, Any]]:
    """The timing study's figures as long-format rows (table "Timing"; the model column is
    the entry's key: "l2g", "l2g.fps" ...)."""
    if not timing:
        return []
    return [
        {
            "table": "Timing",
            "test_set": timing["test_set"],
            "model": key,
            "metric": f"inference_ms_{s}",
            "k": "",
            "mean": timing["models"][key][f"{s}_ms"],
            "std": None,
            "seeds": 1,
        }
        for key in timing_order(timing["models"])
        for s in ("min", "median", "max")
    ]


def timing_lines(timing: dict[str, Any] | None) -> list[str]:
    """The time-complexity table: inference time per shape per model and sampling variant
    (reports/timing.json)."""
    if not timing:
        return []
    lines = [
        "## Time complexity: inference time per shape",
        "",
        f"Milliseconds from the raw view to the filtered, sorted grasps (cleaning, resampling, "
        f"sampling, grouping and the encoder included, nothing cached) on the same "
        f"{timing['clouds']} {timing['test_set']} views, every model in one process "
        f"({timing['device']}, {timing['torch_threads']} threads) after {timing['warmup']} "
        "warm-up runs; GPNet scores every proposal its algorithm forms (no cap). The sampling "
        "variants are the ablation's checkpoints (training steps: their budget).",
        "",
        "| model | training steps | min | median | max | grasps per view | "
        "proposals per view (min-max) |",
        "|---|---|---|---|---|---|---|",
    ]
    for key in timing_order(timing["models"]):
        r = timing["models"][key]
        prop = r.get("proposals")
        span = f"{prop['mean']:.0f} ({prop['min']}-{prop['max']})" if prop else "-"
        name = model_name(r.get("model", key), r.get("variant", "full"))
        lines.append(
            f"| {name} | {r.get('steps', '-')} | {r['min_ms']:.1f} | {r['median_ms']:.1f} | "
            f"{r['max_ms']:.1f} | {r['grasps_per_cloud']:.1f} | {span} |"
        )
    ref = paper_figures.TIMING
    lines += [
        "",
        f"For reference, {ref['source']} (measured by the authors, not by this suite):",
        "",
        "| paper's method (our model) | min (ms) | max (ms) |",
        "|---|---|---|",
    ]
    for method, (model, low, high) in ref["rows"].items():
        lines.append(f"| {method} ({model}) | {1000 * low:.0f} | {1000 * high:.0f} |")
    return lines + [""]


def training_lines(training: Sequence[dict[str, Any]]) -> list[str]:
    """The Training table: every run (main and study), its budget and final losses; seconds
    are the optimiser steps', precomputed the once-per-view encoder features and GPNet
    labels (0 when the per-view cache already held them)."""
    if not training:
        return []
    lines = [
        "## Training",
        "",
        "| run | encoder | steps | batch | points | seconds | precomputed (s) | s/step | "
        "sigma at floor from step | final loss | val loss | val classifier acc / recall | "
        "val predictions within 10 mm / 15 deg of a positive |",
        "|---" * 13 + "|",
    ]
    nan = float("nan")
    for t in training:
        val = t.get("val", {})
        enc = t.get("encoder", {"kind": "pointnet2", "init": "scratch", "frozen": False})
        cells = [
            t.get("run", f"{t['model']}-{t['seed']}"),
            f"{enc['kind']}, {enc['init']}" + (", frozen" if enc["frozen"] else ""),
            str(t["steps"]),
            str(t["batch_size"]),
            str(t["points"]),
            f"{t['seconds']:.0f}",
            f"{enc.get('feature_seconds', 0.0) + enc.get('proposal_seconds', 0.0):.0f}",
            f"{t['seconds_per_step']:.3f}",
            str(t.get("sigma_floor_step") or "-"),
            f"{t['final'].get('loss', nan):.3f}",
            f"{val.get('val_loss', nan):.3f}",
            f"{100 * val.get('val_cls_acc', nan):.1f}% / "
            f"{100 * val.get('val_cls_recall', nan):.1f}%",
            f"{100 * val['val_pred_match']:.1f}%" if "val_pred_match" in val else "-",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return lines + [""]


def write_tables(
    results: Results, out_dir: Path, profile: str, commit: str
) -> list[dict[str, Any]]:
    """Write out_dir/tables.csv and tables.md; returns the CSV rows."""
    metrics, timing = results.metrics, results.timing
    training = list(results.training)
    rank = {m: i for i, m in enumerate(_model_order({t["model"] for t in training}))}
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
        render_markdown(rows, metrics, training, profile, commit, results.pretraining, timing),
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
) -> list[dict[str, Any]]:
    """reports/claims.md: the paper's claims against these metrics (l2g.claims)."""
    rows = all_claims(metrics, timing)
    write_text(Path(out_dir) / "claims.md", claims_markdown(rows, profile, commit))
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
    exist (l2g.figures.study_figures: ablation.png, sweep-m.png, sweep-nn.png,
    fractions.png)."""
    from l2g.figures import (
        qualitative_figure,
        qualitative_objects,
        qualitative_rows,
        study_figures,
        success_coverage_figure,
    )
    from l2g.recording import record_predictions

    folder = Path(out_dir) / "figures"
    written = []
    main = main_runs(metrics)
    for table, test_set, title in TABLES:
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
