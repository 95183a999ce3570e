"""The paper's plots from the metrics JSONs, drawn offscreen with matplotlib (PNG).

Fig. 4 of the paper has four plots, each one figure here: the sampling ablation at every
k (`ablation_figure`), the robustness sweeps over M and nn (`sweep_figure`), the sample
complexity over training fractions (`sweep_figure` with "fraction"); `study_figures` picks
each plot's runs from the studies' metrics (ablation.png, sweep-m.png, sweep-nn.png,
fractions.png). Beside Table I, the success-coverage curve (`success_coverage_figure`); the
qualitative Fig. 5 (`qualitative_figure`). Every point is the mean over seeds, with the
seeds' standard deviation as an error bar where there are several.

The functions take the metrics JSONs (DESIGN.md, "Contracts": model, study, variant, seed,
fraction, sim_success, coverage ...; the sweeps also read the swept key, "m" or "nn") of one
test set and write one PNG atomically; `series` is the reduction they share.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from l2g.io import atomic_path
from l2g.report.claims import SWEPT, Runs, study_of, sweep_defaults
from l2g.report.names import ORDER, VARIANT_NAMES, model_name

Metrics = Sequence[Mapping[str, Any]]

VARIANT_ORDER = tuple(VARIANT_NAMES)
MODEL_ORDER = ORDER
COLOURS = {model: f"C{i}" for i, model in enumerate(MODEL_ORDER)}  # one colour per model
SWEEP_MODELS = ("l2g", "l2g_deco")  # the M and nn sweeps of the paper's Fig. 4
BASELINES = {"l2g": "gpnet", "l2g_deco": "gpnet_deco"}  # each one's GPNet counterpart
SWEPT_AXES = {"m": "sampled contacts", "nn": "neighbourhood size"}
FRACTION_MODELS = ("l2g", "l2g_deco", "gpnet", "gpnet_deco")


def _ordered(keys: set[str], order: Sequence[str]) -> list[str]:
    rank = {k: i for i, k in enumerate(order)}
    return sorted(keys, key=lambda k: (rank.get(k, len(rank)), k))


def metric_value(m: Mapping[str, Any], metric: str, k: int) -> float | None:
    """One metrics JSON's `metric` at top-k% (a fraction in [0, 1], or None)."""
    value = m.get(metric, {}).get(str(k))
    return None if value is None else float(value)


def series(
    metrics: Metrics,
    group: Callable[[Mapping[str, Any]], str],
    x: Callable[[Mapping[str, Any]], float],
    metric: str,
    k: int,
) -> dict[str, list[tuple[float, float, float, int]]]:
    """{group: [(x, mean, std, seeds), ...] sorted by x}: the metric at k averaged over the
    runs (seeds) sharing a group and an x; std 0 for a single seed; runs without a value
    are left out."""
    cells: dict[tuple[str, float], list[float]] = defaultdict(list)
    for m in metrics:
        value = metric_value(m, metric, k)
        if value is not None:
            cells[(group(m), float(x(m)))].append(value)
    out: dict[str, list[tuple[float, float, float, int]]] = defaultdict(list)
    for (g, xv), values in sorted(cells.items()):
        v = np.asarray(values)
        out[g].append((xv, float(v.mean()), float(v.std()) if len(v) > 1 else 0.0, len(v)))
    return dict(out)


def _pyplot() -> Any:
    """matplotlib.pyplot on the offscreen Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _figure(ncols: int, width: float = 3.2, height: float = 3.0) -> tuple[Any, Any]:
    fig, axes = _pyplot().subplots(1, ncols, figsize=(width * ncols, height), squeeze=False)
    return fig, axes[0]


def _save(fig: Any, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    _pyplot().close(fig)
    return path


def ablation_figure(
    metrics: Metrics, path: Path, ks: Sequence[int], title: str = "Sampling ablation"
) -> Path:
    """Simulation success@k of the L2G variants (metrics' "variant"), one group of bars per
    k, the seeds' std as error bars."""
    fig, (ax,) = _figure(1, width=5.0)
    variants = _ordered({m["variant"] for m in metrics}, VARIANT_ORDER)
    width = 0.8 / max(1, len(variants))
    for i, variant in enumerate(variants):
        runs = [m for m in metrics if m["variant"] == variant]
        points = [series(runs, lambda m: "", lambda m, k=k: k, "sim_success", k) for k in ks]
        means = [100 * p[""][0][1] if p else np.nan for p in points]
        stds = [100 * p[""][0][2] if p else 0.0 for p in points]
        ax.bar(
            np.arange(len(ks)) + (i - (len(variants) - 1) / 2) * width,
            means,
            width,
            yerr=stds,
            capsize=2,
            label=model_name("l2g", variant),
        )
    ax.set_xticks(np.arange(len(ks)), [f"{k}%" for k in ks])
    ax.set_xlabel("top-k% of the grasps")
    ax.set_ylabel("simulation success (%)")
    ax.set_title(title)
    ax.set_ylim(0, 1.3 * ax.get_ylim()[1])  # headroom for the legend above the bars
    ax.legend(fontsize=7, ncol=2, loc="upper center")
    return _save(fig, path)


def sweep_figure(
    metrics: Metrics,
    key: str,
    path: Path,
    ks: Sequence[int],
    xlabel: str | None = None,
    title: str | None = None,
    baselines: Metrics = (),
) -> Path:
    """Simulation success@k against the runs' value of `key` ("m", "nn", "fraction"), one
    line per model, one panel per k, the seeds' std as error bars; each model of `baselines`
    (runs without the key, e.g. GPNet's main runs) a dashed horizontal line at its mean."""
    fig, axes = _figure(len(ks))
    models = _ordered({m["model"] for m in metrics}, MODEL_ORDER)
    fixed = _ordered({m["model"] for m in baselines}, MODEL_ORDER)
    for ax, k in zip(axes, ks, strict=True):
        lines = series(metrics, lambda m: m["model"], lambda m: m[key], "sim_success", k)
        for model in models:
            pts = lines.get(model, [])
            if not pts:
                continue
            xs, means, stds, _ = (np.asarray(c) for c in zip(*pts, strict=True))
            ax.errorbar(
                xs,
                100 * means,
                yerr=100 * stds,
                marker="o",
                capsize=2,
                color=COLOURS.get(model),
                label=model_name(model),
            )
        levels = series(baselines, lambda m: m["model"], lambda m: 0.0, "sim_success", k)
        for model in fixed:
            for _, mean, _, _ in levels.get(model, []):
                ax.axhline(
                    100 * mean,
                    linestyle="--",
                    linewidth=1,
                    color=COLOURS.get(model),
                    label=f"{model_name(model)} (main run, full budget)",
                )
        ax.set_xticks(sorted({float(m[key]) for m in metrics}))
        ax.set_title(f"top {k}%")
        ax.set_xlabel(xlabel or key)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("simulation success (%)")
    axes[0].legend(fontsize=7)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def study_figures(
    metrics: Metrics, folder: Path, ks: Sequence[int], test_set: str = "synthetic-test"
) -> list[Path]:
    """The paper's Fig. 4 from the study runs on `test_set`, one PNG per plot in folder:
    ablation.png (the L2G reference and the ablation's variants, at the study budget),
    sweep-m.png and sweep-nn.png (L2G and L2G+DeCo over the robustness study's values, each
    model's reference run at its default; their GPNet counterparts' main runs as dashed
    full-budget lines), fractions.png (the four models' fractions-study runs, fraction 1
    their main runs). A plot whose study has no runs is not drawn."""
    runs = [m for m in metrics if m.get("test_set") == test_set]
    folder = Path(folder)
    written = []

    def reference(model: str) -> list[Mapping[str, Any]]:
        return [m for m in runs if Runs(model, test_set, study="reference").matches(m)]

    ablation = [m for m in runs if study_of(m) == "ablation" and m["model"] == "l2g"]
    if ablation:
        written.append(
            ablation_figure(
                reference("l2g") + ablation,
                folder / "ablation.png",
                ks,
                "Sampling ablation (study budget)",
            )
        )
    for key, name in SWEPT.items():
        sweep: list[Mapping[str, Any]] = []
        for model in SWEEP_MODELS:
            try:
                defaults = sweep_defaults(runs, model, test_set)
            except LookupError:  # no reference run: no default value to sweep away from
                continue
            other = {k: v for k, v in defaults.items() if k != key}
            along = Runs(model, test_set, study="robustness", **other)
            swept = [m for m in runs if along.matches(m)]
            if swept:
                sweep += reference(model) + swept
        if sweep:
            against = {BASELINES[m["model"]] for m in sweep}
            base = [m for m in runs if study_of(m) == "main" and m["model"] in against]
            written.append(
                sweep_figure(
                    sweep,
                    key,
                    folder / f"sweep-{key}.png",
                    ks,
                    f"{name} ({SWEPT_AXES[key]})",
                    f"Robustness to {name} (study budget)",
                    base,
                )
            )
    fractions = [m for m in runs if study_of(m) == "fractions" and m["model"] in FRACTION_MODELS]
    if fractions:
        models = {m["model"] for m in fractions}
        main = [
            {**m, "fraction": 1.0} for m in runs if study_of(m) == "main" and m["model"] in models
        ]
        written.append(
            sweep_figure(
                fractions + main,
                "fraction",
                folder / "fractions.png",
                ks,
                "fraction of the training data",
                "Sample complexity (1: the main runs)",
            )
        )
    return written


def success_coverage_figure(
    metrics: Metrics, path: Path, ks: Sequence[int], title: str = "Success and coverage"
) -> Path:
    """Per model, simulation success@k against coverage@k over the ks (the curve beside the
    paper's Table I), means over seeds, each point labelled with its k."""
    fig, (ax,) = _figure(1, width=4.5, height=3.6)
    models = _ordered({m["model"] for m in metrics}, MODEL_ORDER)
    for model in models:
        runs = [m for m in metrics if m["model"] == model]
        pts = []
        for k in ks:
            s = series(runs, lambda m: "", lambda m: 0.0, "sim_success", k)
            c = series(runs, lambda m: "", lambda m: 0.0, "coverage", k)
            if s and c:
                pts.append((k, 100 * c[""][0][1], 100 * s[""][0][1]))
        if not pts:
            continue
        ks_, cov, succ = zip(*pts, strict=True)
        ax.plot(cov, succ, marker="o", color=COLOURS.get(model), label=model_name(model))
        for k, cx, sy in pts:
            ax.annotate(f"{k}", (cx, sy), fontsize=6, xytext=(2, 2), textcoords="offset points")
    ax.set_xlabel("coverage (%)")
    ax.set_ylabel("simulation success (%)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return _save(fig, path)


def _grasp_colours(outcome: np.ndarray | None, n: int) -> np.ndarray:
    """(n, 3) RGB in [0, 1]: green for a simulated success, red for a failure, grey when
    not simulated."""
    from l2g.data.sim import SUCCESS
    from l2g.tracking.recording import NOT_SIMULATED

    colours = np.tile([0.55, 0.55, 0.55], (n, 1))
    if outcome is not None:
        outcome = np.asarray(outcome)[:n]
        colours[outcome == SUCCESS] = (0.16, 0.7, 0.27)
        colours[(outcome != SUCCESS) & (outcome != NOT_SIMULATED)] = (0.84, 0.1, 0.1)
    return colours


def qualitative_figure(
    rows: Sequence[Mapping[str, Any]],
    models: Sequence[str],
    path: Path,
    ks: Sequence[int],
    max_points: int = 1500,
) -> Path:
    """Fig. 5 of the paper: one row per object, one column per (model, k): the object's cloud
    (grey) and the model's top-k% grasps as gripper wireframes, green where the simulator
    lifted the object, red where it did not.

    rows: {"name": str, "points": (P, 3) m, "predictions": {model: {"centres", "quaternions_wxyz",
    "widths", "sim_outcome"} sorted by score}} (a model without predictions leaves its
    panels empty)."""
    from l2g.grasp import top_count
    from l2g.tracking.recording import STRIPS_PER_GRASP, gripper_lines

    fig = _pyplot().figure(figsize=(1.6 * len(models) * len(ks), 1.7 * len(rows)))
    for r, row in enumerate(rows):
        points = np.asarray(row["points"])
        if len(points) > max_points:  # a fixed thinning, the same for every panel
            points = points[np.linspace(0, len(points) - 1, max_points).astype(int)]
        low, high = points.min(0), points.max(0)
        centre, half = (low + high) / 2, max(0.03, float((high - low).max()) / 2 + 0.02)
        cols = len(models) * len(ks)
        for c, (model, k) in enumerate((m, k) for m in models for k in ks):
            ax = fig.add_subplot(len(rows), cols, r * cols + c + 1, projection="3d")
            ax.scatter(*points.T, s=0.3, c="0.6", depthshade=False)
            pred = row["predictions"].get(model)
            if pred is not None and len(pred["centres"]):
                n = top_count(len(pred["centres"]), k)
                lines = gripper_lines(
                    pred["centres"][:n], pred["quaternions_wxyz"][:n], pred["widths"][:n]
                )
                colours = np.repeat(
                    _grasp_colours(pred.get("sim_outcome"), n), STRIPS_PER_GRASP, axis=0
                )
                for strip, colour in zip(lines, colours, strict=True):
                    ax.plot(*strip.T, color=colour, linewidth=0.6)
            ax.set_xlim(centre[0] - half, centre[0] + half)
            ax.set_ylim(centre[1] - half, centre[1] + half)
            ax.set_zlim(max(0.0, centre[2] - half), centre[2] + half)
            ax.set_box_aspect((1, 1, 1))
            ax.view_init(elev=30, azim=-60)
            ax.set_axis_off()
            if r == 0:
                ax.set_title(f"{model_name(model)} {k}%", fontsize=7)
            if c == 0:
                ax.text2D(0.0, 0.5, row["name"], transform=ax.transAxes, fontsize=6, rotation=90)
    return _save(fig, path)


def qualitative_rows(
    data_root: Path, runs: Mapping[str, str], test_set: str, objects: Sequence[str], view: int = 0
) -> list[dict[str, Any]]:
    """The rows of `qualitative_figure`: for each object, view `view` of its cleaned cloud
    and each model's predictions on it (runs: model -> run name, read from
    data/eval/<run>/<test_set>/predictions/<object>_v<view>.npz; a missing file leaves the
    model out of that row)."""
    from l2g.data.dataset import DataSet, clean_cloud, read_npz, view_points

    ds = DataSet(Path(data_root) / test_set)
    rows = []
    for obj in objects:
        points = clean_cloud(view_points(read_npz(ds.views(obj)), view).astype(np.float64))
        predictions = {}
        for model, run in runs.items():
            path = Path(data_root) / "eval" / run / test_set / "predictions" / f"{obj}_v{view}.npz"
            if path.is_file():
                predictions[model] = read_npz(
                    path, ("centres", "quaternions_wxyz", "widths", "scores", "sim_outcome")
                )
        rows.append({"name": f"{obj}/view_{view}", "points": points, "predictions": predictions})
    return rows


def qualitative_objects(data_root: Path, test_set: str, count: int = 5) -> list[str]:
    """The objects of the qualitative figure, by a rule fixed without looking at results:
    the first object (by id) of each of the first `count` categories (by name) of the test
    set's test objects; with fewer categories (a released set has none), the next objects
    by id after them."""
    from l2g.data.dataset import test_objects

    _, objects = test_objects(Path(data_root), test_set)
    ids = sorted(o["id"] for o in objects)
    first: dict[str, str] = {}
    for obj in sorted(objects, key=lambda o: o["id"]):
        first.setdefault(obj["category"], obj["id"])
    picked = [first[c] for c in sorted(first)[:count]]
    return picked + [i for i in ids if i not in picked][: count - len(picked)]
