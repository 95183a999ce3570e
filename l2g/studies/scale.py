"""A profile's cost on paper (`l2g-exp bench scale`): its units of work times per-unit costs.

The units are counted from the profile's sizes, as its stages would do them: objects, views
rendered, simulator trials of the annotation, views evaluated (each prediction simulated)
and training steps. The per-unit costs are those measured here, read from the committed
default run's reports (`measured_rates`): the objects stage's seconds per object, the render
stage's ms per view and the annotate stage's trials a second on one core, each per set, and
the timing stage's median inference per view for each network and encoder. Both are lower
bounds where the profile is larger than the default run that measured them: the external
objects' seconds grow with `objects.external.drops` (12 measured, 32 in the paper profile),
inference with the cloud and the network (1024 points measured, 10,000 in the paper's).
Two figures are
not measured here and are assumptions, stated as such wherever they are shown: the grasps
simulated per evaluated view (default 100) and the training speed of a GPU (default the
authors' 3.1 shapes a second: about a minute per epoch of 196 shapes, REFERENCE.md).

The CPU parts split per object or view over a pool of worker cores and are taken to scale
perfectly (`l2g-exp bench sim` measured 1.92x on 2 workers): time = units x cost / workers.
Training splits by runs, a run on one GPU: DeCo's pretraining starts first, then the runs
are handed out longest first to the GPU that can start them first, a run on the pretrained
encoder not before the pretraining has ended (`makespan`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from l2g.config import MODELS, Config
from l2g.studies.runs import study_runs

SETS = ("synthetic", "external")
GRASPS_PER_VIEW = 100.0  # assumed: simulated grasps per evaluated view
GPU_SHAPES_PER_S = 3.1  # assumed: the authors' training speed on their GPU


@dataclass(frozen=True)
class Rates:
    """Per-unit costs, seconds on one CPU core unless said otherwise; each mapping by set
    (object_s, view_s, trials_per_s) or by network and encoder ("l2g/pointnet2", predict_s)."""

    object_s: Mapping[str, float]
    view_s: Mapping[str, float]
    trials_per_s: Mapping[str, float]
    predict_s: Mapping[str, float]
    grasps_per_view: float = GRASPS_PER_VIEW
    gpu_shapes_per_s: float = GPU_SHAPES_PER_S


@dataclass(frozen=True)
class Job:
    """One run on one GPU: its seconds, and whether it waits for DeCo's pretraining (a run
    on the pretrained encoder) or is that pretraining."""

    seconds: float
    pretrained: bool = False
    pretraining: bool = False


@dataclass(frozen=True)
class Part:
    """One part of the work: its one-worker seconds and how they were reached."""

    name: str
    seconds: float
    arithmetic: str
    jobs: Sequence[Job] = field(default_factory=tuple)  # the GPU parts' runs


def _read(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(
            f"{path}: a stage report the per-unit costs are read from ({err}); run the "
            "default profile's stages or give a --reports-root that has them"
        ) from None


def measured_rates(
    reports: Path,
    grasps_per_view: float = GRASPS_PER_VIEW,
    gpu_shapes_per_s: float = GPU_SHAPES_PER_S,
) -> Rates:
    """The per-unit costs in a run's reports folder (reports/data/*.json, timing.json)."""
    reports = Path(reports)
    objects = {s: _read(reports / "data" / f"objects-{s}.json") for s in SETS}
    render = {s: _read(reports / "data" / f"render-{s}.json") for s in SETS}
    annotate = {s: _read(reports / "data" / f"annotate-{s}.json") for s in SETS}
    timing = _read(reports / "timing.json")["models"]
    predict = {}
    for key, row in timing.items():
        if key in MODELS:  # the main models; the study variants share their networks
            network, encoder, _ = MODELS[key]
            predict[f"{network}/{encoder}"] = row["median_ms"] / 1000
    return Rates(
        object_s={s: float(objects[s]["seconds_per_object"]) for s in SETS},
        view_s={s: render[s]["ms_per_view"] / 1000 for s in SETS},
        trials_per_s={s: float(annotate[s]["trials_per_s"]) for s in SETS},
        predict_s=predict,
        grasps_per_view=grasps_per_view,
        gpu_shapes_per_s=gpu_shapes_per_s,
    )


def object_counts(config: Config) -> dict[str, int]:
    """Objects per set: every category's splits; the external set at its most resting poses
    (max_poses of each mesh: an upper bound, a mesh may rest in fewer)."""
    syn, ext = config.objects.synthetic, config.objects.external
    return {
        "synthetic": len(syn.categories) * (syn.train + syn.val + syn.test),
        "external": ext.count * ext.max_poses,
    }


def _views(config: Config) -> int:
    """The views evaluated per test object."""
    per = config.evaluate.views_per_object
    return min(per, config.render.views) if per else config.render.views


def _predict(rates: Rates, model: str) -> float:
    network, encoder, _ = MODELS[model]
    key = f"{network}/{encoder}"
    if key not in rates.predict_s:
        raise ValueError(f"no measured inference time for {key} (model {model})")
    return rates.predict_s[key]


def evaluation_runs(config: Config) -> list[tuple[str, str, tuple[str, ...]]]:
    """(run, model, test sets) of every evaluation: the main runs on both sets, the study
    runs on the synthetic test split (as dvc.yaml's stages)."""
    seeds = config.train.seeds
    runs = [
        (f"{m}-{s}", m, SETS)
        for m in (*config.train.models, *config.train.deco_models)
        for s in seeds
    ]
    runs += [(r.name(s), r.model, ("synthetic",)) for r in study_runs(config) for s in seeds]
    return runs


def parts(config: Config, rates: Rates) -> list[Part]:
    """The profile's work in parts, CPU parts first, then the GPU parts (those with jobs)."""
    n = object_counts(config)
    cand, views = config.annotate.candidates, config.render.views
    out = [
        Part(
            "objects",
            sum(n[s] * rates.object_s[s] for s in SETS),
            " + ".join(f"{n[s]:,} {s} x {rates.object_s[s]:.2f} s" for s in SETS),
        ),
        Part(
            "rendering",
            sum(n[s] * views * rates.view_s[s] for s in SETS),
            " + ".join(f"{n[s] * views:,} views x {1000 * rates.view_s[s]:.0f} ms" for s in SETS),
        ),
        Part(
            "annotation",
            sum(n[s] * cand / rates.trials_per_s[s] for s in SETS),
            " + ".join(
                f"{count(n[s] * cand)} trials / {rates.trials_per_s[s]:.0f} trials/s" for s in SETS
            ),
        ),
    ]
    syn = config.objects.synthetic
    tests = {"synthetic": len(syn.categories) * syn.test * _views(config)}
    tests["external"] = n["external"] * _views(config)
    calibration = len(syn.categories) * syn.val * _views(config)  # predicted, not simulated
    trials, predicted, seconds = 0.0, 0, 0.0
    for _, model, sets in evaluation_runs(config):
        calibrates = config.evaluate.calibrate and MODELS[model][0] == "l2g"
        views_run = sum(tests[s] for s in sets) + (calibration if calibrates else 0)
        predicted += views_run
        seconds += views_run * _predict(rates, model)
        for s in sets:
            trials += tests[s] * rates.grasps_per_view
            seconds += tests[s] * rates.grasps_per_view / rates.trials_per_s[s]
    out.append(
        Part(
            "evaluation",
            seconds,
            f"{len(evaluation_runs(config))} runs: {predicted:,} predictions at "
            f"{1000 * min(rates.predict_s.values()):.0f}-{1000 * max(rates.predict_s.values()):.0f}"
            f" ms + {count(trials)} trials ({rates.grasps_per_view:g} a view, assumed)",
        )
    )
    shape_s = 1 / rates.gpu_shapes_per_s
    batch, steps = config.train.batch_size, config.train.steps
    models = (*config.train.models, *config.train.deco_models)
    main_steps = [(steps, m) for m in models for _ in config.train.seeds]
    study = [(r.steps(config), r.model) for r in study_runs(config) for _ in config.train.seeds]
    study_steps = [n for n, _ in study]
    jobs = tuple(
        Job(n * batch * shape_s, pretrained=MODELS[m][2] == "pretrained")
        for n, m in (*main_steps, *study)
    )
    out.append(
        Part(
            "training",
            sum(j.seconds for j in jobs),
            f"{len(jobs)} runs ({len(main_steps)} main x {steps:,} steps, {len(study_steps)} "
            f"study runs {sum(study_steps):,}) x batch {batch} / {rates.gpu_shapes_per_s:g} "
            "shapes/s",
            jobs,
        )
    )
    pre = config.pretrain
    out.append(
        Part(
            "DeCo pretraining",
            pre.steps * pre.batch_size * shape_s,
            f"{pre.steps:,} steps x batch {pre.batch_size} / {rates.gpu_shapes_per_s:g} shapes/s",
            (Job(pre.steps * pre.batch_size * shape_s, pretraining=True),),
        )
    )
    return out


def makespan(jobs: Sequence[Job], gpus: int) -> float:
    """The time `gpus` GPUs take for the jobs, one job a GPU at a time: the pretraining first
    (at 0 on a GPU of its own), then those that need not wait for it, then those that do,
    each longest first on the GPU where it can start soonest (a pretrained job not before the
    pretraining's end)."""
    free = [0.0] * gpus
    ready = 0.0
    for job in [j for j in jobs if j.pretraining]:
        free[0] += job.seconds
        ready = free[0]
    for job in sorted(
        (j for j in jobs if not j.pretraining), key=lambda j: (j.pretrained, -j.seconds)
    ):
        starts = [max(f, ready) if job.pretrained else f for f in free]
        gpu = starts.index(min(starts))
        free[gpu] = starts[gpu] + job.seconds
    return max(free)


def count(n: float) -> str:
    """A count as the tables show it: 810, 25.6 M."""
    return f"{n / 1e6:.1f} M" if n >= 1e6 else f"{n:,.0f}"


def duration(seconds: float) -> str:
    """Seconds in words a table can hold: 40 s, 1.5 min, 12 min, 3.4 h, 120 h."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.{1 if seconds < 600 else 0}f} min"
    hours = seconds / 3600
    return f"{hours:.1f} h" if hours < 100 else f"{hours:,.0f} h"


def table(
    config: Config,
    rates: Rates,
    workers: Sequence[int] = (1, 8, 64),
    gpus: Sequence[int] = (1, 8),
) -> str:
    """The two Markdown tables: CPU parts over worker cores, GPU parts over GPUs."""
    all_parts = parts(config, rates)
    cpu = [p for p in all_parts if not p.jobs]
    gpu = [p for p in all_parts if p.jobs]
    lines = [
        "| part | units x cost per unit (one core) | "
        + " | ".join(f"{w} worker{'s' * (w > 1)}" for w in workers)
        + " |",
        "|---|---|" + "---|" * len(workers),
    ]
    for p in cpu:
        cells = " | ".join(duration(p.seconds / w) for w in workers)
        lines.append(f"| {p.name} | {p.arithmetic} | {cells} |")
    total = sum(p.seconds for p in cpu)
    lines.append(
        "| **CPU total** | | " + " | ".join(f"**{duration(total / w)}**" for w in workers) + " |"
    )
    lines += [
        "",
        "| part | units / rate (estimate) | "
        + " | ".join(f"{g} GPU{'s' * (g > 1)}" for g in gpus)
        + " |",
        "|---|---|" + "---|" * len(gpus),
    ]
    for p in gpu:
        cells = " | ".join(duration(makespan(p.jobs, g)) for g in gpus)
        lines.append(f"| {p.name} | {p.arithmetic} | {cells} |")
    jobs = [j for p in gpu for j in p.jobs]
    lines.append(
        "| **GPU total** | a run a GPU; the pretraining first, its runs after it | "
        + " | ".join(f"**{duration(makespan(jobs, g))}**" for g in gpus)
        + " |"
    )
    return "\n".join(lines)
