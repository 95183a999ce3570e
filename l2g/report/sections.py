"""The report's sections beside Tables I and II: the Studies table (the paper's Fig. 4 runs,
one row per run and k), the paper's own figures, DeCo's pretraining, the time-complexity
table and the training runs."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from typing import Any

from l2g.config import MODELS
from l2g.report import paper_figures
from l2g.report.claims import STUDIES, SWEPT, study_of, sweep_defaults
from l2g.report.common import (
    BLOCKS,
    count_text,
    mean_std,
    pct_text,
    tables,
    view_counts,
    zero_value,
)
from l2g.report.names import MODEL_NAMES, ORDER, VARIANT_NAMES, model_name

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
            mean, std, n = mean_std([zero_value(r, "sim_success", k) for r in runs])
            rows.append({"table": "Studies", "test_set": fields["test_set"], "model": label,
                         "metric": "sim_success", "k": int(k), "mean": mean, "std": std,
                         "seeds": n})  # fmt: skip
    return rows


def study_lines(
    metrics: Sequence[dict[str, Any]], titles: Mapping[str, str] | None = None
) -> list[str]:
    """The Studies section of tables.md: every study run's fields and simulation success@k."""
    groups = study_groups(metrics)
    if not groups:
        return []
    lines = [
        "## Studies: the runs of the paper's Fig. 4",
        "",
        "Simulation success@k of every study run, a view without a grasp counted as zero (as "
        "the first block of Tables I and II and the claims). The reference runs are L2G and "
        "L2G+DeCo "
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
    for _, test_set, title in tables(titles):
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
                cells.append(
                    pct_text(*mean_std([zero_value(r, "sim_success", str(k)) for r in runs]))
                )
            counts = view_counts(runs)
            cells.append(count_text(*mean_std(counts["views_without_grasps"]), digits=0))
            cells.append(count_text(*mean_std(counts["grasps_per_view"])))
            cells.append(count_text(*mean_std(counts["score_min"]), digits=2))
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
    labels (0 when the per-view cache already held them); the plateau check of the main runs
    (`l2g.evaluation.plateau`): validation success@10 at three quarters of the steps and at the
    end."""
    if not training:
        return []
    checked = [t["plateau"] for t in training if t.get("plateau")]
    views = max((c["views"] for c in checked), default=0)
    lines = [
        "## Training",
        "",
        *(
            [
                "Plateau check (main runs): simulation success@10 on the validation objects "
                f"({views} views; views without a grasp counted as zero, at the authors' 0.5) "
                "at the last checkpoint at or before three quarters of the steps and at the "
                f"end; a run is flat when the last quarter changed it by at most "
                f"{100 * checked[0]['flat_within']:.0f} points (one view is "
                f"{100 / max(1, views):.1f}). Study runs are not checked (README: the studies).",
                "",
            ]
            if checked
            else []
        ),
        "| run | encoder | steps | batch | points | seconds | precomputed (s) | s/step | "
        "sigma at floor from step | final loss | val loss | val classifier acc / recall | "
        "val predictions within 10 mm / 15 deg of a positive | "
        "val success@10 at 3/4 -> end (last quarter) |",
        "|---" * 14 + "|",
    ]
    nan = float("nan")
    for t in training:
        val = t.get("val", {})
        classifier = "val_cls_acc" in val and math.isfinite(val["val_cls_acc"])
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
            f"{100 * val['val_cls_acc']:.1f}% / {100 * val.get('val_cls_recall', nan):.1f}%"
            if classifier
            else "-",  # GPNet has no grasp classifier over annotations: none to score
            f"{100 * val['val_pred_match']:.1f}%" if "val_pred_match" in val else "-",
            _plateau_cell(t.get("plateau")),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return lines + [""]


def _plateau_cell(plateau: dict[str, Any] | None) -> str:
    """ "62.5 -> 65.6 (+3.1, flat)", the end alone without a three-quarter point, "-" unchecked."""
    if not plateau or not plateau["points"]:
        return "-"
    points = [f"{100 * p['success_zero']:.1f}" for p in plateau["points"]]
    change = plateau["last_quarter_change"]
    if change is None:
        return points[-1]
    verdict = "flat" if plateau["flat"] else "not flat"
    return f"{points[0]} -> {points[-1]} ({100 * change:+.1f}, {verdict})"
