"""The stage commands beyond data: train, budget, evaluate, score, validate and report, each
the same call as its DVC stage."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from l2g.cli.common import (
    SET_NAME,
    JsonOpt,
    ModelArg,
    ParamsOpt,
    ProfileDataOpt,
    ProfileOpt,
    ReportsOpt,
    SeedOpt,
    WorkersOpt,
    app,
    check_device,
    check_model,
    device_of,
    fail,
    flag,
    read_config,
    roots_of,
    worker_count,
)
from l2g.cli.runs import missing_data


@app.command("train")
def train_cmd(
    model: str = ModelArg,
    seed: int = SeedOpt,
    params: Path = ParamsOpt,
    profile: str | None = ProfileOpt,
    data_root: Path | None = ProfileDataOpt,
    reports_root: Path | None = ReportsOpt,
    nproc: int = typer.Option(
        1,
        "--nproc",
        metavar="N",
        min=1,
        help="Processes of a data-parallel run (torchrun, DDP): train.batch_size is split "
        "over them, so it must be a multiple of it.",
    ),
) -> None:
    """Train a model (the DVC stage train@MODEL-SEED); resumes an interrupted run."""
    import os

    model = check_model(model)
    cfg = read_config(params, profile)
    if cfg.train.batch_size % nproc:
        fail(f"train.batch_size {cfg.train.batch_size} does not split over --nproc {nproc}")
    check_device(cfg.train.device, "train.device")
    from l2g.config import MODELS
    from l2g.data.dataset import DataSet
    from l2g.paths import pretrained_path

    data_root, reports_root = roots_of(cfg, data_root, reports_root)
    DataSet(data_root / "synthetic").read_manifest()  # before the run's folder is made
    from l2g.distributed import launch, process_group
    from l2g.pipeline.models import train_stage

    if MODELS[model][2] == "pretrained":
        from l2g.training.pretrain import deco_config, load_pretrained

        try:
            load_pretrained(pretrained_path(data_root), deco_config(cfg.model))
        except ValueError as err:
            fail(f"{model} starts from pretrained DeCo weights: {err}")
    device = device_of(cfg.train.device, "train.device")
    if nproc > 1 and "WORLD_SIZE" not in os.environ:  # launch the ranks, each runs this command
        argv = ["train", model, "--seed", str(seed), "--params", str(params)]
        argv += ["--profile", profile] if profile else []
        argv += ["--data-root", str(data_root), "--reports-root", str(reports_root)]
        raise typer.Exit(launch(argv, nproc))
    with process_group(device) as ranks:
        report = train_stage(cfg, model, seed, data_root, reports_root)
    if ranks.main:
        typer.echo(json.dumps({k: report[k] for k in ("model", "seed", "steps", "seconds")}))


@app.command("budget")
def budget_cmd(
    models: list[str] = typer.Option(
        [], "--model", metavar="MODEL", help="Only this model (repeatable; default: budget.models)."
    ),
    settings: list[str] = typer.Option(
        [],
        "--setting",
        metavar="NAME",
        help="Only this setting of budget.settings (repeatable; default: all).",
    ),
    seconds: float | None = typer.Option(
        None,
        "--seconds",
        metavar="S",
        min=0.001,
        help="Training seconds per run (default: budget.seconds).",
    ),
    force: bool = flag("force", "Run again what has finished."),
    report_only: bool = flag(
        "report-only", "Only rewrite budget.md and the PNGs from finished runs."
    ),
    params: Path = ParamsOpt,
    profile: str | None = ProfileOpt,
    data_root: Path | None = ProfileDataOpt,
    reports_root: Path | None = ReportsOpt,
    workers: int | None = WorkersOpt,
) -> None:
    """The budget study on the validation objects (l2g/studies/budget.py): each model under each
    setting trained for a fixed time, validation curves against training seconds, then
    <reports>/budget.md and one PNG per model. Finished runs are kept and reused."""
    import dataclasses

    chosen = [check_model(m) for m in models]
    cfg = read_config(params, profile)
    if seconds is not None:
        cfg = dataclasses.replace(cfg, budget=dataclasses.replace(cfg.budget, seconds=seconds))
    check_device(cfg.train.device, "train.device")
    unknown = sorted(set(settings) - set(cfg.budget.settings))
    if unknown:
        fail(f"--setting {unknown[0]}: not in budget.settings ({', '.join(cfg.budget.settings)})")
    from l2g.data.dataset import DataSet
    from l2g.paths import project_root
    from l2g.studies.budget import budget_run, runs, write_report
    from l2g.tracking.tracker import Tracker, git_commit

    data_root, reports_root = roots_of(cfg, data_root, reports_root)
    todo = runs(cfg, chosen, settings)
    if not report_only:
        DataSet(data_root / "synthetic").read_manifest()
        device_of(cfg.train.device, "train.device")
        tracker = Tracker(root=project_root(reports_root))
        for model, name, setting in todo:
            try:
                run = budget_run(
                    cfg, model, name, setting, data_root, reports_root, tracker,
                    worker_count(workers), force=force,
                )  # fmt: skip
            except FileNotFoundError as err:  # DeCo's weights not pretrained yet
                fail(str(err))
            end = run["curve"][-1]
            typer.echo(
                f"{run['run']}: {run['steps']} steps in {run['train_seconds']:.0f} s, val "
                f"success@10 {100 * end['success_zero']['10']:.1f}% (no grasp as 0), "
                f"{end['views_without_grasps']} of {end['views']} views without a grasp, "
                f"last quarter {100 * (run['last_quarter_change'] or 0):+.1f} points"
            )
    try:
        written = write_report(reports_root, cfg.profile, git_commit(project_root(reports_root)))
    except ValueError as err:  # no finished run, or a file that is not one
        fail(str(err))
    typer.echo(f"budget report: {written[0]} ({len(written) - 1} PNG)")


@app.command("evaluate")
def evaluate_cmd(
    model: str = ModelArg,
    seed: int = SeedOpt,
    params: Path = ParamsOpt,
    profile: str | None = ProfileOpt,
    data_root: Path | None = ProfileDataOpt,
    reports_root: Path | None = ReportsOpt,
    workers: int | None = WorkersOpt,
) -> None:
    """Evaluate a trained model on both test sets (the DVC stage evaluate@MODEL-SEED)."""
    model = check_model(model)
    cfg = read_config(params, profile)
    check_device(cfg.train.device, "train.device")
    data_root, reports_root = roots_of(cfg, data_root, reports_root)
    from l2g.bench import run_checkpoint

    checkpoint = run_checkpoint(data_root, model, seed)
    if not checkpoint.is_file():
        overlay = "" if profile is None else f" --profile {profile}"
        fail(
            f"{checkpoint}: no checkpoint of {model} seed {seed}; train it first: "
            f"`l2g-exp train {model} --seed {seed}{overlay}`"
        )
    from l2g.data.dataset import DataSet
    from l2g.pipeline.common import TEST_SETS

    for test_set in TEST_SETS:  # both, before minutes are spent on the first
        DataSet(data_root / test_set).read_manifest()
    device_of(cfg.train.device, "train.device")
    from l2g.pipeline.models import evaluate_stage

    out = evaluate_stage(cfg, model, seed, data_root, reports_root, worker_count(workers))
    for test_set, s in out.items():
        typer.echo(f"{test_set}: sim success {s['sim_success']}, rule success {s['rule_success']}")


@app.command("score")
def score_cmd(
    predictions: Path = typer.Argument(
        ...,
        metavar="DIR",
        help="A folder of <object>_v<view>.npz files: centres, quaternions_wxyz, scores.",
    ),
    name: str = typer.Option(
        ..., "--name", metavar="NAME", help="The method's name: its row in the tables."
    ),
    set_name: str = typer.Option(
        "synthetic",
        "--set",
        metavar="SET",
        help="The set whose views they are (synthetic, external, yours).",
    ),
    split: str = typer.Option(
        "test", "--split", metavar="SPLIT", help="The set's split: test (or val)."
    ),
    params: Path = ParamsOpt,
    profile: str | None = ProfileOpt,
    data_root: Path | None = ProfileDataOpt,
    reports_root: Path | None = ReportsOpt,
    workers: int | None = WorkersOpt,
) -> None:
    """Score any method's grasps with the evaluate stage's metrics (l2g/evaluation/score.py): every
    grasp simulated and matched to the annotations of the set's `split` views (the profile's
    evaluate settings: its views per object, k levels, match tests). Writes
    <reports>/metrics/scored.NAME-SET.json (a row of the tables at the next report) and an
    MLflow run score-NAME-SET in the experiment "main", tagged stage=score."""
    from dataclasses import asdict

    from l2g.config import MODELS

    if not SET_NAME.fullmatch(name) or name.split("-")[0].split(".")[0] in MODELS:
        fail(
            f"--name {name!r}: a plain name (letters, digits, - and _) that is not one of the "
            f"suite's models {sorted(MODELS)}, whose runs' files it would mix with"
        )
    if not SET_NAME.fullmatch(set_name):
        fail(f"--set {set_name!r}: a set's folder name under --data-root")
    if split not in ("test", "val"):
        fail(f"--split {split!r}: test or val")
    cfg = read_config(params, profile)
    data_root, reports_root = roots_of(cfg, data_root, reports_root)
    from l2g.data.dataset import DatasetError
    from l2g.evaluation.score import ScoreError, score_set
    from l2g.io import write_json
    from l2g.paths import project_root
    from l2g.pipeline.models import _flat_metrics
    from l2g.tracking.tracker import Tracker, ended, git_commit

    ecfg = cfg.evaluate
    try:
        summary, rows = score_set(
            predictions, data_root, set_name, ecfg, cfg.train.visible_radius, split,
            worker_count(workers), progress=True,
        )  # fmt: skip
    except (ScoreError, DatasetError) as err:
        fail(str(err))
    summary = {
        "model": name, "encoder": "-", "seed": 0, "study": "main", "variant": "full",
        "fraction": 1.0, "m": None, "nn": None, "steps": None, "run": f"scored.{name}",
        "scored": str(Path(predictions).resolve()), **summary, "profile": cfg.profile,
        "commit": git_commit(project_root(reports_root)),
    }  # fmt: skip
    short = summary["test_set"]
    path = reports_root / "metrics" / f"scored.{name}-{set_name}.json"
    write_json(path, summary)
    tracker = Tracker(root=project_root(reports_root))
    run_id = tracker.start("main", f"score-{name}-{set_name}",  # beside the models it joins
                           {"stage": "score", "model": name, "test_set": short,
                            "profile": cfg.profile}, {"evaluate": asdict(ecfg)})  # fmt: skip
    with ended(tracker, run_id):
        tracker.log_metrics(run_id, _flat_metrics(summary, set_name))
        tracker.log_artifact(run_id, path, "metrics")
    k = str(ecfg.ks[0])
    ok, zero = summary["sim_success"][k], summary["counted_as_zero"]["sim_success"][k]
    typer.echo(
        f"{name} on {short}: {summary['views']} views ({summary['views_without_file']} without a "
        f"file), {summary['views_without_grasps']} without a grasp; simulation success@{k} "
        f"{'-' if ok is None else f'{100 * ok:.1f}'}% ({100 * (zero or 0):.1f}% with those as 0)"
        f" -> {path}"
    )


@app.command("validate")
def validate_cmd(
    checkpoint: Path = typer.Argument(
        ...,
        metavar="CHECKPOINT",
        exists=True,
        dir_okay=False,
        help="A checkpoint.pt of any model.",
    ),
    params: Path = ParamsOpt,
    profile: str | None = ProfileOpt,
    data_root: Path | None = ProfileDataOpt,
    workers: int | None = WorkersOpt,
    as_json: bool = JsonOpt,
) -> None:
    """Evaluate a checkpoint on the synthetic set's validation objects, as the evaluate stage
    does the test objects (the profile's evaluate settings): for comparing budgets and
    settings without touching a test object. Writes nothing."""
    cfg = read_config(params, profile)
    data_root, _ = roots_of(cfg, data_root)
    device = device_of(cfg.train.device, "train.device")
    from l2g.data.dataset import DatasetError
    from l2g.device import denormals_flushed
    from l2g.evaluation.evaluate import evaluate_set, load_predictor

    ecfg = cfg.evaluate
    manifest = data_root / "synthetic" / "manifest.json"
    with denormals_flushed():
        try:
            predictor, payload = load_predictor(checkpoint, None, ecfg, device)
            if not manifest.is_file():  # the checkpoint loads: where are its objects?
                fail(missing_data(str(manifest), data_root, profile, params, checkpoint))
            summary, _, _ = evaluate_set(
                predictor, data_root, "synthetic", ecfg, cfg.train.visible_radius,
                worker_count(workers), split="val",
            )  # fmt: skip
        except (DatasetError, ValueError) as err:  # CheckpointError is a ValueError
            fail(str(err))
        out = {
            "checkpoint": str(checkpoint),
            "model": payload["model"],
            "step": payload["step"],
            "views": summary["views"],
            "views_without_grasps": summary["views_without_grasps"],
            "sim_success": summary["sim_success"],
            "sim_success_zero": summary["counted_as_zero"]["sim_success"],
            "coverage": summary["coverage"],
        }
        if as_json:
            typer.echo(json.dumps(out))
            return

        def pct(values: dict) -> str:
            return " / ".join("-" if v is None else f"{100 * v:.1f}" for v in values.values())

        typer.echo(
            f"{checkpoint} ({out['model']}, step {out['step']}), validation objects, "
            f"{out['views']} views, {out['views_without_grasps']} without a grasp\n"
            f"  sim success@{'/'.join(out['sim_success'])}: {pct(out['sim_success'])}% "
            f"(views without a grasp as 0: {pct(out['sim_success_zero'])}%)"
        )


@app.command("report")
def report_cmd(params: Path = ParamsOpt, profile: str | None = ProfileOpt) -> None:
    """Write the profile's tables, claims and figures from its metrics (the DVC stage report;
    the default profile's reports/tables.md, tables.csv, claims.md, figures/)."""
    from l2g.pipeline.studies import report_stage

    cfg = read_config(params, profile)
    reports = cfg.paths.reports_root
    if not any((reports / "metrics").glob("*.json")):
        fail(
            f"{reports / 'metrics'}: no metrics to report; evaluate a model first "
            "(`l2g-exp evaluate l2g`) or run the pipeline (`dvc repro`)"
        )
    report_stage(cfg, reports, cfg.paths.data_root)
    typer.echo(f"wrote {reports / 'tables.md'}, tables.csv, claims.md, figures/")
