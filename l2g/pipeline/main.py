"""The entry point of the DVC model stages (stages/train.py, evaluate.py, study.py,
pretrain_deco.py, timing.py, report.py): `python stages/<stage>.py [MODEL SEED]`."""

from __future__ import annotations

from l2g.params import one_line_errors

# dvc.yaml's metrics: one file at one path for every profile (each profile's headline is also
# in its own reports folder), so that `dvc exp show` lines up a profile's experiment with the
# default's; `l2g-exp repro --profile` puts the workspace's back after the experiment.
DVC_METRICS = "reports/headline.json"


@one_line_errors
def model_stage_main(stage: str, argv: list[str]) -> None:
    """Entry point of the DVC model stages: `python stages/<stage>.py MODEL SEED` (train,
    evaluate) or `python stages/report.py`, in the repo root, reading ./params.yaml (a bad
    value, a diverged training: one line, l2g.params.one_line_errors)."""
    from l2g.params import stage_config
    from l2g.pipeline.common import record_stage_modules
    from l2g.workers.pool import default_workers, use_backend

    record_stage_modules()
    config = stage_config("params.yaml")
    use_backend(config.workers.backend)
    data, reports = config.paths.data_root, config.paths.reports_root
    # Each family's module imported where it runs: a stage process holds only the code it runs
    # (tests/test_stage_deps.py checks that against the stage's deps in dvc.yaml).
    if stage == "report":
        from pathlib import Path

        from l2g.io import write_bytes
        from l2g.pipeline.studies import report_stage

        report_stage(config, reports, data)
        own = Path(reports) / "headline.json"
        if own.resolve() != Path(DVC_METRICS).resolve():
            write_bytes(Path(DVC_METRICS), own.read_bytes())
        return
    if stage == "timing":
        from l2g.pipeline.studies import timing_stage

        timing_stage(config, data, reports)
        return
    if stage == "study":
        from l2g.pipeline.studies import study_stage

        if len(argv) != 2 or not argv[1].isdigit():
            raise SystemExit("usage: python stages/study.py KEY SEED (e.g. l2g.fps 0)")
        study_stage(config, argv[0], int(argv[1]), data, reports, workers=default_workers())
        return
    from l2g.pipeline.models import evaluate_stage, pretrain_stage, train_stage

    if stage == "pretrain_deco":
        pretrain_stage(config, data, reports)
        return
    if len(argv) != 2 or not argv[1].isdigit():
        raise SystemExit(f"usage: python stages/{stage}.py MODEL SEED")
    model, seed = argv[0], int(argv[1])
    if stage == "train":
        train_stage(config, model, seed, data, reports, workers=default_workers())
    elif stage == "evaluate":
        evaluate_stage(config, model, seed, data, reports, workers=default_workers())
    else:
        raise SystemExit(f"unknown model stage {stage!r}")
