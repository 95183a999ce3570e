"""The study stages (the paper's Fig. 4 runs, trained and evaluated like the main runs), the
timing study, and the report stage that writes the tables, claims and figures."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np

from l2g.config import (
    Config,
)
from l2g.data.dataset import read_npz, view_points
from l2g.io import write_json
from l2g.paths import project_root
from l2g.pipeline.common import run_name, torch_threads
from l2g.studies.runs import study_runs
from l2g.tracking.tracker import ended, git_commit


def study_dvc_stage(key: str, seed: int) -> str:
    """The DVC stage (as its matrix names it) of a study run: ablation@fps-0, robustness_m@
    l2g-50-0, robustness_nn@l2g_deco-40-0, fractions@gpnet-0.25-0, reference@l2g-0."""
    from l2g.studies.runs import parse_key

    run = parse_key(key)
    if run.study == "reference":
        return f"reference@{run.model}-{seed}"
    if run.study == "ablation":
        return f"ablation@{run.variant}-{seed}"
    if run.study == "fractions":
        return f"fractions@{run.model}-{run.fraction:g}-{seed}"
    swept, value = ("m", run.m) if run.m is not None else ("nn", run.nn)
    return f"robustness_{swept}@{run.model}-{value}-{seed}"


def study_stage(
    config: Config,
    key: str,
    seed: int,
    data_root: Path = Path("data"),
    reports_root: Path = Path("reports"),
    workers: int = 1,
    progress: bool = True,
) -> dict[str, dict]:
    """One run of a study (`l2g.studies.runs`, key e.g. l2g.fps): trained into
    data/runs/<key>-<seed>, then evaluated like the main runs on the synthetic test split
    (`evaluate_run`); MLflow experiment = the study."""
    from l2g.pipeline.models import _train_run, evaluate_run
    from l2g.studies.runs import parse_key

    run = parse_key(key)
    name = run.name(seed)
    fields = run.fields(config)
    dvc_stage = study_dvc_stage(key, seed)
    _train_run(
        run.config(config), run.model, seed, name, fields, dvc_stage, data_root, reports_root,
        progress,
    )  # fmt: skip
    checkpoint = Path(data_root) / "runs" / name / "checkpoint.pt"
    return evaluate_run(
        config, run.model, seed, name, checkpoint, fields, dvc_stage, ("synthetic",),
        data_root, reports_root, workers, progress,
    )  # fmt: skip


def timing_clouds(data_root: Path, count: int) -> list[tuple[str, int, np.ndarray]]:
    """The timing study's clouds: (object, view, raw points) of the synthetic test split,
    the first view of every object, then the second of each, ... at most `count`."""
    from l2g.data.dataset import test_objects

    ds, objects = test_objects(Path(data_root), "synthetic")
    views = {o["id"]: read_npz(ds.views(o["id"]), ("points", "offsets")) for o in objects}
    out: list[tuple[str, int, np.ndarray]] = []
    for v in range(max((len(x["offsets"]) - 1 for x in views.values()), default=0)):
        for o in objects:
            if len(out) < count and v < len(views[o["id"]]["offsets"]) - 1:
                out.append((o["id"], v, view_points(views[o["id"]], v)))
    if not out:
        raise ValueError(f"{ds.root}: no test views to time")
    return out


def timing_stage(
    config: Config, data_root: Path = Path("data"), reports_root: Path = Path("reports")
) -> dict:
    """The time-complexity study: every trained model of the profile (its first seed) and the
    ablation's L2G variants (keys l2g.<variant>) on the same test clouds, one after the other
    in this process, each after `timing.warmup` untimed runs; raw cloud to filtered grasps
    (`l2g.evaluation.evaluate.Predictor`), GPNet scoring every proposal its algorithm forms.
    reports/timing.json; one MLflow run per model in the experiment `timing`. (~90 lines:
    most of it the report's and the MLflow run's fields, written out where they are made.)"""
    from l2g.config import MODELS
    from l2g.data.dataset import view_rng
    from l2g.device import denormals_flushed, resolve_device
    from l2g.evaluation.evaluate import load_predictor
    from l2g.tracking.tracker import Tracker

    ecfg, tcfg = config.evaluate, config.timing
    seed = config.train.seeds[0]
    device = resolve_device(config.train.device)
    with denormals_flushed():
        clouds = timing_clouds(Path(data_root), tcfg.clouds)
        tracker = Tracker(root=project_root(reports_root))
        results: dict[str, dict] = {}
        timed = [(model, model, run_name(model, seed), "full")
                 for model in [*config.train.models, *config.train.deco_models]]  # fmt: skip
        timed += [(f"l2g.{v}", "l2g", f"l2g.{v}-{seed}", v) for v in config.studies.ablation]
        for key, model, name, variant in timed:
            checkpoint = Path(data_root) / "runs" / name / "checkpoint.pt"
            predictor, payload = load_predictor(checkpoint, model, ecfg, device, proposal_cap=0)
            first_id, first_view, first_cloud = clouds[0]
            for _ in range(tcfg.warmup):
                predictor(first_cloud, view_rng(ecfg.seed, first_id, first_view))
            preds = [predictor(raw, view_rng(ecfg.seed, oid, v)) for oid, v, raw in clouds]
            ms = np.array([1000.0 * p.seconds for p in preds])
            result = {
                "model": model,
                "variant": variant,
                "steps": int(payload["step"]),
                "encoder": MODELS[model][1],
                "seed": seed,
                "points": predictor.points,
                "min_ms": float(ms.min()),
                "median_ms": float(np.median(ms)),
                "max_ms": float(ms.max()),
                "mean_ms": float(ms.mean()),
                "ms": [round(float(t), 3) for t in ms],  # per cloud, in the order of "views"
                "grasps_per_cloud": float(np.mean([len(p.scores) for p in preds])),
            }
            if MODELS[model][0] == "gpnet":
                n = np.array([p.proposals for p in preds])
                result["proposals"] = {
                    "mean": float(n.mean()),
                    "min": int(n.min()),
                    "max": int(n.max()),
                }
                result["capped"] = int(sum(p.capped for p in preds))  # 0: every proposal scored
            results[key] = result
            run_id = tracker.start(
                "timing",
                f"timing-{name}",
                {
                    "stage": "timing",
                    "dvc_stage": "timing",
                    "study": "timing",
                    "model": model,
                    "encoder": MODELS[model][1],
                    "variant": variant,
                    "seed": seed,
                    "fraction": 1.0,
                    "steps": int(payload["step"]),
                    "params_hash": payload["run_hash"],
                    "profile": config.profile,
                },
                {"timing": asdict(tcfg)},
            )
            with ended(tracker, run_id):
                tracker.log_metrics(
                    run_id,
                    {
                        k: v
                        for k, v in result.items()
                        if k.endswith("_ms") or k == "grasps_per_cloud"
                    },
                )
        report = {
            "test_set": "synthetic-test",
            "clouds": len(clouds),
            "views": [f"{oid}/view_{v}" for oid, v, _ in clouds],
            "warmup": tcfg.warmup,
            "device": str(device),
            "torch_threads": torch_threads(),
            "models": results,
            "profile": config.profile,
            "commit": git_commit(Path.cwd()),
        }
        write_json(Path(reports_root) / "timing.json", report)
        return report


def profile_runs(config: Config) -> set[str]:
    """The runs whose metrics the profile's stages write: its main runs and study runs, at
    every seed of train.seeds."""
    seeds = config.train.seeds
    models = [*config.train.models, *config.train.deco_models]
    return {run_name(m, s) for m in models for s in seeds} | {
        run.name(s) for run in study_runs(config) for s in seeds
    }


def report_stage(
    config: Config, reports_root: Path = Path("reports"), data_root: Path = Path("data")
) -> list[dict]:
    """reports/tables.md and tables.csv from reports/metrics (the profile's runs and scored
    methods only), reports/train, reports/pretrain and reports/timing.json;
    reports/headline.json; reports/claims.md; reports/figures/ (with the qualitative scene's
    recording, from the predictions under data/eval)."""
    from l2g.report.common import set_titles
    from l2g.report.tables import headline, read_results, write_claims, write_figures, write_tables

    reports_root = Path(reports_root)
    commit = git_commit(project_root(reports_root))
    results = read_results(reports_root, config.profile, profile_runs(config))
    titles = set_titles(Path(data_root))
    rows = write_tables(results, reports_root, config.profile, commit, titles)
    write_json(reports_root / "headline.json", headline(results.metrics))
    write_claims(
        results.metrics,
        results.timing,
        reports_root,
        config.profile,
        commit,
        titles,
        project_root(reports_root),
    )
    write_figures(results.metrics, Path(data_root), reports_root, config.evaluate.ks)
    return rows
