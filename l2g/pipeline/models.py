"""The model stages: DeCo's pretraining, the main trainings and their evaluation on the test
sets (the metrics JSON, the Rerun recordings, MLflow), and the entry point of the DVC model
stages (`model_stage_main`)."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from l2g.config import (
    Config,
)
from l2g.io import write_json, write_npz
from l2g.paths import cache_folder, pretrained_path, project_root
from l2g.pipeline.common import (
    TEST_SETS,
    _prune_folder,
    dvc_stage_family,
    run_name,
    study_experiments,
)
from l2g.tracking.tracker import ended, git_commit


def pretrain_stage(
    config: Config,
    data_root: Path = Path("data"),
    reports_root: Path = Path("reports"),
    progress: bool = True,
) -> dict:
    """DeCo's self-supervised pretraining into data/pretrain/deco.pt, logged to MLflow, its
    metrics in reports/pretrain/deco.json and its curves in reports/recordings/pretrain-deco.rrd."""
    from l2g.tracking.recording import record_scalars
    from l2g.tracking.tracker import Tracker
    from l2g.training.pretrain import deco_config, pretrain

    tracker = Tracker(root=project_root(reports_root))
    result = pretrain(
        config.pretrain,
        deco_config(config.model),
        pretrained_path(data_root),
        tracker,
        tags={"dvc_stage": "pretrain_deco", "profile": config.profile},
        progress=progress,
    )
    report = {
        **result.report,
        "profile": config.profile,
        "mlflow_run_id": result.run_id,
        "commit": git_commit(Path.cwd()),
    }
    write_json(Path(reports_root) / "pretrain" / "deco.json", report)
    recording = Path(reports_root) / "recordings" / "pretrain-deco.rrd"
    record_scalars(recording, result.history)
    if result.run_id:
        tracker.log_artifact(result.run_id, recording, "recording")
    return report


def train_stage(
    config: Config,
    model: str,
    seed: int,
    data_root: Path = Path("data"),
    reports_root: Path = Path("reports"),
    progress: bool = True,
    workers: int = 1,
) -> dict:
    """Train one (model, seed) into data/runs/<run>/checkpoint.pt (resuming an interrupted
    run), log it to MLflow, write reports/train/<run>.json and the training curves as
    reports/recordings/train-<run>.rrd. The run is evaluated on the validation objects at
    three quarters of its steps and at its end, the plateau check (`l2g.evaluation.plateau`), with
    `workers` simulation processes."""
    from l2g.studies.runs import main_fields

    name = run_name(model, seed)
    return _train_run(
        config,
        model,
        seed,
        name,
        main_fields(config),
        f"{dvc_stage_family('train', model)}@{name}",
        data_root,
        reports_root,
        progress,
        recording=True,
        plateau_workers=workers,
    )


def _train_run(
    config: Config,
    model: str,
    seed: int,
    name: str,
    fields: dict,
    dvc_stage: str,
    data_root: Path,
    reports_root: Path,
    progress: bool,
    recording: bool = False,
    plateau_workers: int | None = None,
) -> dict:
    """One training run into data/runs/<name>/: MLflow (experiment fields["study"]), its
    report reports/train/<name>.json with the study fields and, with recording, the training
    curves as reports/recordings/train-<name>.rrd. With plateau_workers, the plateau check
    (`l2g.evaluation.plateau.PlateauCheck`, its points in data/runs/<name>/plateau.json) runs at the
    checkpoints and its summary is the report's "plateau". Of a data-parallel run's
    processes, rank 0 alone tracks, checks and writes (l2g/distributed.py); the others
    return the report without the plateau."""
    from l2g.config import MODELS
    from l2g.device import resolve_device
    from l2g.distributed import current
    from l2g.evaluation.plateau import PlateauCheck
    from l2g.tracking.recording import record_scalars
    from l2g.tracking.tracker import Tracker
    from l2g.training.train import train

    main = current().main
    tracker = Tracker(root=project_root(reports_root)) if main else None
    run_dir = Path(data_root) / "runs" / name
    check = None
    if plateau_workers is not None and main:
        device = resolve_device(config.train.device)
        check = PlateauCheck(config, device, data_root, run_dir / "plateau.json", plateau_workers)
    result = train(
        config,
        model,
        seed,
        Path(data_root),
        run_dir,
        tracker,
        tags={"dvc_stage": dvc_stage, "study": str(fields["study"])},
        progress=progress,
        pretrained=pretrained_path(data_root) if MODELS[model][2] == "pretrained" else None,
        experiment=study_experiments(str(fields["study"]))[0],
        label=name,
        cache=cache_folder(data_root),
        on_checkpoint=check,
    )
    report = {
        **result.report,
        **fields,
        "run": name,
        "mlflow_run_id": result.run_id,
        "commit": git_commit(Path.cwd()),
    }
    if not main:
        return report
    if check is not None:
        report["plateau"] = check.summary()
        check.log(tracker, result.run_id)
    write_json(Path(reports_root) / "train" / f"{name}.json", report)
    if recording:
        path = Path(reports_root) / "recordings" / f"train-{name}.rrd"
        record_scalars(path, result.history)
        if result.run_id:
            tracker.log_artifact(result.run_id, path, "recording")
    return report


def _flat_metrics(summary: dict, prefix: str) -> dict[str, float]:
    out = {}
    for name in ("sim_success", "rule_success", "rule_success_strict", "coverage"):
        for k, v in summary[name].items():
            out[f"{prefix}/{name}_{k}"] = v
    for k, v in summary["counted_as_zero"]["sim_success"].items():
        out[f"{prefix}/sim_success_zero_{k}"] = v
    out[f"{prefix}/views_without_grasps"] = summary["views_without_grasps"]
    out[f"{prefix}/score_min"] = summary.get("score_min", 0.5)
    authors = summary.get("authors_threshold")
    if authors:  # the authors' 0.5, from the same predictions
        for k, v in authors["sim_success"].items():
            out[f"{prefix}/at_0.5/sim_success_{k}"] = v
        out[f"{prefix}/at_0.5/views_without_grasps"] = authors["views_without_grasps"]
    out[f"{prefix}/random_candidate"] = summary["random_candidate"]["success"]
    if summary["inference_ms"]:
        out[f"{prefix}/inference_ms_median"] = summary["inference_ms"]["median"]
    return out


def evaluate_stage(
    config: Config,
    model: str,
    seed: int,
    data_root: Path = Path("data"),
    reports_root: Path = Path("reports"),
    workers: int = 1,
    progress: bool = True,
) -> dict[str, dict]:
    """Evaluate one trained main run on every test set (`evaluate_run`, with recordings)."""
    from l2g.studies.runs import main_fields

    name = run_name(model, seed)
    return evaluate_run(
        config,
        model,
        seed,
        name,
        Path(data_root) / "runs" / name / "checkpoint.pt",
        main_fields(config),
        f"{dvc_stage_family('evaluate', model)}@{name}",
        TEST_SETS,
        data_root,
        reports_root,
        workers,
        progress,
        record=True,
    )


def _write_predictions(folder: Path, records: list[dict], rows: list[dict]) -> None:
    """A test set's predictions, one npz per view under folder/predictions/ (the views no
    longer evaluated removed), and the per-view rows as folder/views.json, without their
    inference times (the metrics file has their spread): the same bytes on a rerun."""
    keep = set()
    for rec in records:
        stem = f"{rec['object']}_v{rec['view']}"
        keep.add(stem)
        write_npz(
            folder / "predictions" / f"{stem}.npz",
            **{k: rec[k] for k in ("centres", "quaternions_wxyz", "widths", "scores")},
            contacts=rec["contacts"],
            cos=rec["cos"],
            sim_outcome=rec["sim_outcome"],
        )
    _prune_folder(folder / "predictions", keep, ".npz")
    write_json(
        folder / "views.json", [{k: v for k, v in r.items() if k != "inference_ms"} for r in rows]
    )


def evaluate_run(
    config: Config,
    model: str,
    seed: int,
    name: str,
    checkpoint: Path,
    fields: dict,
    dvc_stage: str,
    test_sets: tuple[str, ...],
    data_root: Path = Path("data"),
    reports_root: Path = Path("reports"),
    workers: int = 1,
    progress: bool = True,
    record: bool = False,
) -> dict[str, dict]:
    """Evaluate a checkpoint on `test_sets` (evaluate section of config): predictions per
    view under data/eval/<name>/<set>/, per-view rows there as views.json, the metrics JSON
    (with the study `fields`) as reports/metrics/<name>-<set>.json and, with record, a Rerun
    recording reports/recordings/<name>-<set>.rrd; one MLflow run in each experiment of the
    study (`study_experiments`)."""
    from l2g.config import AUTHORS_SCORE_MIN, MODELS
    from l2g.device import denormals_flushed, resolve_device
    from l2g.evaluation.evaluate import calibrate, evaluate_set, load_predictor
    from l2g.models.gpnet import GPNet
    from l2g.tracking.recording import record_predictions
    from l2g.tracking.tracker import Tracker

    ecfg = config.evaluate
    device = resolve_device(config.train.device)
    with denormals_flushed():
        predictor, payload = load_predictor(checkpoint, model, ecfg, device)
        calibration = None  # GPNet thresholds inside its inference, before its NMS
        if ecfg.calibrate and not isinstance(predictor.net, GPNet):
            calibration = calibrate(predictor, Path(data_root), "synthetic", ecfg)
            predictor.score_min = calibration["threshold"]
        # the authors' 0.5 from the same predictions wherever they were cut lower (a
        # profile's evaluate.score_min may be lower: its block is still at 0.5)
        also_at = AUTHORS_SCORE_MIN if predictor.score_min < AUTHORS_SCORE_MIN else None
        tracker = Tracker(root=project_root(reports_root))
        described = {"model": model, "encoder": MODELS[model][1],
                     "encoder_init": MODELS[model][2], "seed": seed, **fields}  # fmt: skip
        tags = {
            "stage": "evaluate",
            "dvc_stage": dvc_stage,
            **described,
            "params_hash": payload["run_hash"],
            "profile": config.profile,
        }
        run_ids = [
            tracker.start(experiment, f"evaluate-{name}", tags, {"evaluate": asdict(ecfg)})
            for experiment in study_experiments(str(fields["study"]))
        ]
        with ended(tracker, *run_ids):
            out: dict[str, dict] = {}
            for test_set in test_sets:
                summary, rows, records = evaluate_set(
                    predictor, Path(data_root), test_set, ecfg, config.train.visible_radius,
                    workers=workers, progress=progress, also_at=also_at,
                )  # fmt: skip
                summary = {
                    **described,
                    "run": name,
                    **summary,
                    "calibration": calibration,
                    "profile": config.profile,
                    "commit": git_commit(Path.cwd()),
                    "device": str(device),
                }
                _write_predictions(Path(data_root) / "eval" / name / test_set, records, rows)
                metrics_path = Path(reports_root) / "metrics" / f"{name}-{test_set}.json"
                write_json(metrics_path, summary)
                if record:
                    shown = [r for r in records if r["view"] < ecfg.record_views_per_object]
                    recording = Path(reports_root) / "recordings" / f"{name}-{test_set}.rrd"
                    record_predictions(recording, shown, ecfg.ks)
                    for run_id in run_ids:
                        tracker.log_artifact(run_id, recording, "recording")
                for run_id in run_ids:
                    tracker.log_metrics(run_id, _flat_metrics(summary, test_set))
                    tracker.log_artifact(run_id, metrics_path, "metrics")
                out[test_set] = summary
        return out
