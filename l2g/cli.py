"""The `l2g-exp` command line. Every command calls the same l2g.pipeline functions as the
DVC stages, so `l2g-exp data render synthetic` and `dvc repro render@synthetic` are the
same code."""

from __future__ import annotations

import importlib
import json
import re
import sys
from pathlib import Path
from typing import NoReturn

import typer
from typer.core import TyperGroup

from l2g.config import MODELS, Config, ConfigError, load_config, profile_path
from l2g.workers import default_workers

# the library's errors a user can act on, each naming its file or setting: (module, class)
USER_ERRORS = (
    ("l2g.config", "ConfigError"),
    ("l2g.dataset", "DatasetError"),
    ("l2g.train", "CheckpointError"),
    ("l2g.cloud_io", "CloudError"),
    ("l2g.recording", "RecordingError"),
    ("l2g.objects.checks", "MeshError"),
)


def one_line(text: object) -> str:
    """A message as one line: its lines joined, YAML's caret markers dropped."""
    lines = (line.strip() for line in str(text).splitlines())
    return " ".join(line for line in lines if line and set(line) != {"^"})


def fail(message: str) -> NoReturn:
    """`error: MESSAGE` as one line on stderr, exit code 2 (the code of a usage error)."""
    typer.echo(f"error: {one_line(message)}", err=True)
    raise typer.Exit(2)


# click's exceptions, or those of the copy of click that typer vendors (typer >= 0.2x)
_click_errors = importlib.import_module(typer.BadParameter.__module__)
UsageError = _click_errors.UsageError
NoArgsIsHelp = getattr(_click_errors, "NoArgsIsHelpError", ())  # click >= 8.2: a bare group


def is_user_error(err: BaseException) -> bool:
    """Whether `err` is one of USER_ERRORS (a module not imported raised none of them, so
    checking costs no import)."""
    return any(
        isinstance(err, getattr(sys.modules[module], name))
        for module, name in USER_ERRORS
        if module in sys.modules
    )


class OneLineErrors(TyperGroup):
    """The command group: every error is one line on stderr, `error: ...`, exit code 2, never
    a traceback or a usage box: click's usage errors (a bad number, a missing argument), the
    USER_ERRORS any command lets through, and a file the system refuses (OSError)."""

    def invoke(self, ctx: typer.Context) -> object:
        try:
            return super().invoke(ctx)
        except NoArgsIsHelp:
            raise  # a bare `l2g-exp data`: its help
        except UsageError as err:
            where = err.ctx.command_path if err.ctx else ctx.command_path
            fail(f"{err.format_message().rstrip('.')} (see `{where} --help`)")
        except OSError as err:
            if err.filename is None:
                raise
            fail(f"{err.filename}: {err.strerror or err}")
        except Exception as err:
            if is_user_error(err):
                fail(str(err))
            raise

    def make_context(self, *args: object, **kwargs: object) -> typer.Context:
        try:
            return super().make_context(*args, **kwargs)
        except NoArgsIsHelp:
            raise
        except UsageError as err:  # the top level's own: `l2g-exp --bad`
            fail(f"{err.format_message().rstrip('.')} (see `l2g-exp --help`)")


SET_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*")  # an imported set's folder under data/
RESERVED_FOLDERS = ("runs", "eval", "cache", "pretrain", "profiles")  # data/'s own folders

app = typer.Typer(
    cls=OneLineErrors,
    help="L2G reproducibility suite: data, training, evaluation, reports.",
    no_args_is_help=True,
    add_completion=False,
)
data_app = typer.Typer(
    help="Create grasp data: objects -> render -> annotate.", no_args_is_help=True
)
bench_app = typer.Typer(help="Benchmarks that print measured figures.", no_args_is_help=True)
app.add_typer(data_app, name="data")
app.add_typer(bench_app, name="bench")

ParamsOpt = typer.Option(Path("params.yaml"), "--params", help="The default profile.")
ProfileOpt = typer.Option(None, "--profile", help="Overlay: a name in profiles/ or a path.")
DataRootOpt = typer.Option(
    Path("data"), "--data-root", file_okay=False, help="Where the data sets live."
)
ProfileDataOpt = typer.Option(
    None,
    "--data-root",
    file_okay=False,
    help="Where the data sets live (default: the profile's paths.data).",
)
ReportsOpt = typer.Option(
    None,
    "--reports-root",
    file_okay=False,
    help="Where reports are written (default: the profile's paths.reports).",
)
WorkersOpt = typer.Option(
    None, "--workers", min=1, help="Worker processes (default: $L2G_WORKERS, else one per core)."
)
JsonOpt = typer.Option(False, "--json", help="Print one JSON object on stdout.")
ModelArg = typer.Argument(
    "l2g",
    help="The model: l2g, l2g_deco, l2g_deco_scratch, gpnet or gpnet_deco (l2g.config.MODELS).",
)
SeedOpt = typer.Option(0, "--seed", min=0, help="The training seed.")


def _config(params: Path, profile: str | None) -> Config:
    """params.yaml with the profile overlaid; a missing or malformed file or a bad key is a
    one-line error naming the file."""
    if not params.is_file():
        fail(f"--params {params}: {'a directory' if params.is_dir() else 'no such file'}")
    if profile is not None:
        path = profile_path(params, profile)
        if not path.is_file():
            known = ", ".join(sorted(f.stem for f in (params.parent / "profiles").glob("*.yaml")))
            fail(
                f"--profile {profile}: {path} is {'a directory' if path.is_dir() else 'missing'} "
                f"(a profile is a name in {params.parent / 'profiles'}/: {known}; or a .yaml path)"
            )
    try:
        return load_config(params, profile)
    except ConfigError as err:
        fail(str(err))


def _model(name: str) -> str:
    """A model's name, checked against l2g.config.MODELS."""
    if name not in MODELS:
        fail(f"unknown model {name!r}: one of {', '.join(MODELS)}")
    return name


def _workers(workers: int | None) -> int:
    """--workers, else $L2G_WORKERS, else one per core."""
    if workers is not None:
        return workers
    try:
        return default_workers()
    except ValueError as err:
        fail(str(err))


def _device(spec: str, source: str):  # -> torch.device, torch imported only here
    """The torch device of `spec` (auto | cpu | cuda | cuda:N) from the setting `source`."""
    from l2g.device import resolve_device

    try:
        return resolve_device(spec)
    except ValueError:
        fail(f"{source} {spec}: no CUDA device on this machine (use cpu, or auto)")
    except RuntimeError:
        fail(f"{source} {spec}: not a device (auto, cpu, cuda or cuda:N)")


def _roots(cfg, data_root: Path | None, reports_root: Path | None = None) -> tuple[Path, Path]:
    """--data-root / --reports-root, else the profile's own folders (its paths)."""
    return data_root or cfg.paths.data_root, reports_root or cfg.paths.reports_root


def _data_stage(
    stage: str,
    set_name: str,
    params: Path,
    profile: str | None,
    data_root: Path | None,
    reports_root: Path | None,
    workers: int | None,
) -> None:
    from l2g.dataset import DatasetError
    from l2g.pipeline import run_data_stage

    if not SET_NAME.fullmatch(set_name):
        fail(f"SET {set_name!r}: a set's folder name under --data-root (letters, digits, - and _)")
    cfg = _config(params, profile)
    data_root, reports_root = _roots(cfg, data_root, reports_root)
    try:
        report = run_data_stage(
            stage,
            set_name,
            cfg,
            data_root,
            reports_root,
            workers=_workers(workers),
        )
    except (DatasetError, ValueError) as err:
        fail(str(err))
    typer.echo(json.dumps({k: v for k, v in report.items() if k != "categories"}, indent=2))


def _register_data_stage(stage: str, set_help: str, doc: str) -> None:
    """`l2g-exp data STAGE SET`: the same call as the DVC stage STAGE@SET."""

    def command(
        set_name: str = typer.Argument(..., metavar="SET", help=set_help),
        params: Path = ParamsOpt,
        profile: str | None = ProfileOpt,
        data_root: Path | None = ProfileDataOpt,
        reports_root: Path | None = ReportsOpt,
        workers: int | None = WorkersOpt,
    ) -> None:
        _data_stage(stage, set_name, params, profile, data_root, reports_root, workers)

    command.__doc__ = doc
    data_app.command(stage)(command)


_register_data_stage(
    "objects",
    "synthetic | external",
    "Build a set's objects: meshes, collision parts, URDFs and the manifest.",
)
_register_data_stage(
    "render", "a set under --data-root", "Render partial point clouds of every object of a set."
)
_register_data_stage(
    "annotate",
    "a set under --data-root",
    "Sample antipodal candidates and label each in the simulator.",
)


def _check_new_set_name(name: str) -> None:
    """A new set's --name: a plain folder name under --data-root, not a built-in set or one
    of data/'s own folders (one exit-2 line otherwise)."""
    from l2g.pipeline import DATA_SETS

    if not SET_NAME.fullmatch(name):
        fail(
            f"--name {name!r}: a set's name is its folder under --data-root: letters, digits, "
            "'-' and '_', starting with a letter or digit"
        )
    if name in DATA_SETS or name in RESERVED_FOLDERS:
        fail(f"--name {name}: a built-in set or folder of data/; choose another name")


@data_app.command("import")
def data_import(
    mesh_dir: Path = typer.Argument(..., help="A directory of .obj/.stl/.ply meshes."),
    name: str = typer.Option(..., "--name", help="The set's name: data/NAME/."),
    scale: float | None = typer.Option(
        None, "--scale", help="Multiply vertices by this (e.g. 0.001 for mm)."
    ),
    params: Path = ParamsOpt,
    profile: str | None = ProfileOpt,
    data_root: Path | None = ProfileDataOpt,
    reports_root: Path | None = ReportsOpt,
    workers: int | None = WorkersOpt,
) -> None:
    """Import your meshes as a set (resting poses as for the external set); then run
    `l2g-exp data render NAME` and `l2g-exp data annotate NAME`."""
    from l2g.io import write_json
    from l2g.pipeline import import_meshes

    _check_new_set_name(name)
    if scale is not None and not scale > 0:
        fail(f"--scale {scale}: must be > 0 (0.001 for meshes in millimetres)")
    if not mesh_dir.is_dir():
        what = "a file" if mesh_dir.exists() else "nothing there"
        fail(f"{mesh_dir}: not a directory ({what}); pass the folder of your meshes")
    cfg = _config(params, profile)
    data_root, reports_root = _roots(cfg, data_root, reports_root)
    try:
        report = import_meshes(
            mesh_dir, data_root / name, cfg.objects.external, scale, _workers(workers)
        )
    except ValueError as err:
        fail(str(err))
    write_json(reports_root / "data" / f"objects-{name}.json", report)
    typer.echo(
        f"{report['objects']} objects in {data_root / name}; {len(report['skipped'])} skipped"
    )
    for skip in report["skipped"]:
        typer.echo(f"  skipped {skip['source']}: {skip['reason']}")


@data_app.command("import-released")
def data_import_released(
    path: Path = typer.Argument(..., help="A released data folder (ShapeNetSem-8, YCB-8, ...)."),
    name: str = typer.Option(..., "--name", help="The set's name: data/NAME/."),
    resolution: int = typer.Option(
        224,
        "--resolution",
        min=0,
        help="Depth maps resized to this square, as the authors' "
        "loader (224); 0 keeps each map's own size.",
    ),
    val_share: float = typer.Option(
        0.1,
        "--val-share",
        min=0.0,
        max=0.5,
        help="Share of the training list held out as validation objects (the release has none).",
    ),
    params: Path = ParamsOpt,
    profile: str | None = ProfileOpt,
    data_root: Path | None = ProfileDataOpt,
    reports_root: Path | None = ReportsOpt,
) -> None:
    """Read the released benchmark's layout (l2g/released.py) into a set of the suite:
    depth back-projected as the authors' loader, candidates and labels, URDFs and meshes.
    Then `l2g-exp score` or the evaluate stage run on it like any set."""
    from l2g.io import write_json
    from l2g.released import ReleasedError, import_released

    _check_new_set_name(name)
    cfg = _config(params, profile)
    data_root, reports_root = _roots(cfg, data_root, reports_root)
    try:
        report = import_released(path, data_root / name, resolution, val_share)
    except ReleasedError as err:
        fail(str(err))
    write_json(reports_root / "data" / f"objects-{name}.json", report)
    typer.echo(
        f"{report['objects']} objects in {data_root / name} ({report['splits']}); "
        f"{len(report['skipped'])} skipped"
    )
    for skip in report["skipped"]:
        typer.echo(f"  skipped {skip['id']}: {skip['reason']}")


@data_app.command("export-released")
def data_export_released(
    set_name: str = typer.Argument(..., metavar="SET", help="A set of the suite."),
    path: Path = typer.Argument(..., help="The folder to write the released layout into."),
    params: Path = ParamsOpt,
    profile: str | None = ProfileOpt,
    data_root: Path | None = ProfileDataOpt,
) -> None:
    """Write a set in the released benchmark's layout (depth maps, CameraInfo, candidates
    with the simulator's +15 mm offset, labels, URDFs, split lists), for the authors' code."""
    from l2g.dataset import DatasetError
    from l2g.released import ReleasedError, export_released

    if not SET_NAME.fullmatch(set_name):
        fail(f"SET {set_name!r}: a set's folder name under --data-root")
    if path.exists() and any(path.iterdir()):
        fail(f"{path}: not empty; export into a new folder")
    cfg = _config(params, profile)
    data_root, _ = _roots(cfg, data_root)
    try:
        report = export_released(data_root / set_name, path)
    except (ReleasedError, DatasetError) as err:
        fail(str(err))
    typer.echo(f"{report['objects']} objects of {set_name} -> {path} ({report['splits']})")


@data_app.command("stats")
def data_stats(data_root: Path = DataRootOpt, as_json: bool = JsonOpt) -> None:
    """Objects, views, candidates, outcome histogram and positive rate per category."""
    from l2g.pipeline import data_stats as compute

    if not data_root.is_dir():
        fail(
            f"--data-root {data_root}: no such directory (build a set first: "
            "`l2g-exp data objects synthetic`, or `dvc repro`)"
        )
    stats = compute(data_root)
    if as_json:
        typer.echo(json.dumps(stats))
        return
    if not stats["sets"]:
        typer.echo(f"no data sets under {data_root}/ (run `dvc repro` or `l2g-exp data objects`)")
    for name, s in stats["sets"].items():
        rate = "-" if s["positive_rate"] is None else f"{100 * s['positive_rate']:.1f}%"
        typer.echo(
            f"{name}: {s['objects']} objects {s['splits']}, {s['views']} views, "
            f"{s['grasps']} grasps, positive {rate}, skipped {s['skipped']}"
        )
        for cat, c in s["categories"].items():
            typer.echo(
                f"  {cat:<14} {c['objects']:>4} objects {c['grasps']:>8} grasps "
                f"positive {100 * c['positive_rate']:5.1f}%  {c['outcomes']}"
            )


@bench_app.command("sim")
def bench_sim(
    workers: int | None = WorkersOpt,
    candidates: int = typer.Option(1000, min=1, help="Candidates per bench object (8 objects)."),
    sample: int = typer.Option(3000, min=1, help="Stratified sample for the agreement."),
    no_agreement: bool = typer.Option(
        False, "--no-agreement", help="Skip the (slow) faithful-mode labels."
    ),
    as_json: bool = JsonOpt,
) -> None:
    """Simulator speed (fast mode) and its agreement with the faithful GPNet protocol."""
    from l2g.bench import bench_sim as run

    r = run(_workers(workers), candidates, sample, not no_agreement)
    if as_json:
        typer.echo(json.dumps(r))
        return
    typer.echo(
        f"fast mode, {r['trials']} procedural candidates: "
        f"{r['trials_per_s_per_core']:.0f} trials/s on one core, "
        f"{r['trials_per_s_all_workers']:.0f} trials/s on {r['workers']} workers "
        f"(x{r['speedup']:.2f})"
    )
    typer.echo(
        f"  {r['ms_per_full_trial']:.2f} ms per full close-and-lift trial, "
        f"{r['ms_per_start_collision']:.3f} ms per start collision"
    )
    typer.echo(f"  outcomes {r['count_by_outcome']}")
    if "agreement_fast_vs_faithful" in r:
        typer.echo(
            f"  agreement with faithful on {r['agreement_sample']} stratified candidates: "
            f"{100 * r['agreement_fast_vs_faithful']:.1f}% "
            f"({100 * r['agreement_reaching_close']:.1f}% of those reaching the close; "
            f"success label {100 * r['agreement_success_label']:.1f}%)"
        )
        typer.echo(f"  per fast outcome class: {r['agreement_per_class']}")


@bench_app.command("render")
def bench_render(
    views: int = typer.Option(20, min=1, help="Views per bench object."),
    width: int = typer.Option(640, min=1, help="Image width in pixels."),
    height: int = typer.Option(480, min=1, help="Image height in pixels."),
    as_json: bool = JsonOpt,
) -> None:
    """ms per view of the ray-casting renderer (target: <= 60 ms at 640 x 480)."""
    from l2g.bench import bench_render as run

    result = run(views=views, width=width, height=height)
    if as_json:
        typer.echo(json.dumps(result))
        return
    typer.echo(
        f"render {result['width']}x{result['height']}: {result['ms_per_view']:.1f} ms per "
        f"view (median of {result['views']}, max {result['ms_per_view_max']:.1f} ms), "
        f"{result['points_per_view_median']:.0f} points per view"
    )


def _bench_models(
    specs: list[str], cfg: Config, data_root: Path, seed: int
) -> dict[str, Path | None]:
    """--model NAME[=CHECKPOINT] (default: every model of the profile) -> name -> the
    checkpoint to time: the one given, else the run's (`l2g.bench.run_checkpoint`, as
    `l2g-exp evaluate` reads it) when it exists, else None (fresh weights)."""
    from l2g.bench import run_checkpoint

    models: dict[str, Path | None] = {}
    for spec in specs or [*cfg.train.models, *cfg.train.deco_models]:
        name, sep, path = spec.partition("=")
        if name not in MODELS:
            fail(f"--model {spec}: unknown model {name!r}; one of {', '.join(MODELS)}")
        if not sep:
            default = run_checkpoint(data_root, name, seed)
            models[name] = default if default.is_file() else None
        elif not path:
            fail(f"--model {spec}: no checkpoint after '='; NAME=CHECKPOINT or NAME alone")
        elif not Path(path).is_file():
            what = "a directory (pass its checkpoint.pt)" if Path(path).is_dir() else "no such file"
            fail(f"--model {spec}: {path}: {what}")
        else:
            models[name] = Path(path)
    return models


@bench_app.command("infer")
def bench_infer(
    model: list[str] = typer.Option(
        None,
        "--model",
        help="NAME to time that model, NAME=CHECKPOINT for a given checkpoint (repeatable); "
        "default: every model of the profile (train.models and train.deco_models). A model "
        "without a checkpoint is timed from its run's, DATA_ROOT/runs/NAME-SEED/checkpoint.pt, "
        "when it exists, else with fresh (untrained) weights, said on screen and in the JSON.",
    ),
    views: int = typer.Option(5, min=1, help="Views per bench object (8 objects, 640 x 480)."),
    device: str = typer.Option("cpu", help="cpu | cuda | cuda:N | auto."),
    fresh_proposal_cap: int | None = typer.Option(
        None,
        "--fresh-proposal-cap",
        min=0,
        help="GPNet with fresh weights scores at most this many proposals a cloud (0: every "
        "one of its ~10^5); default: the profile's evaluate.proposal_cap. A trained GPNet "
        "scores every proposal, as the timing stage.",
    ),
    seed: int | None = typer.Option(
        None, "--seed", min=0, help="The runs' seed (default: the profile's first)."
    ),
    params: Path = ParamsOpt,
    profile: str | None = ProfileOpt,
    data_root: Path | None = ProfileDataOpt,
    as_json: bool = JsonOpt,
) -> None:
    """Inference time per shape, raw cloud to grasps, on fixed rendered clouds; progress per
    model and cloud on stderr."""
    from l2g.bench import FRESH, run_checkpoint, timed_as
    from l2g.bench import bench_infer as run

    cfg = _config(params, profile)
    data_root, _ = _roots(cfg, data_root)
    seed = cfg.train.seeds[0] if seed is None else seed
    models = _bench_models(model, cfg, data_root, seed)
    _device(device, "--device")
    result = run(
        models, cfg, views=views, device=device, fresh_proposal_cap=fresh_proposal_cap,
        progress=True,
    )  # fmt: skip
    if as_json:
        typer.echo(json.dumps(result))
        return
    for name, r in result.items():
        proposals = ""
        if "proposals_mean" in r:
            proposals = f", {r['scored_mean']:.0f} of {r['proposals_mean']:.0f} scored"
        typer.echo(
            f"{name} ({timed_as(r)}{proposals}): median {r['median_ms']:.1f} ms per shape "
            f"(min {r['min_ms']:.1f}, max {r['max_ms']:.1f}) over {r['clouds']} clouds of "
            f"{r['points']} points"
        )
    fresh = [name for name, r in result.items() if r["weights"] == FRESH]
    if fresh:
        where = run_checkpoint(data_root, "MODEL", seed)
        typer.echo(
            f"fresh weights: {', '.join(fresh)} (no {where}): the network's cost, not a trained "
            f"model's; train one with `l2g-exp train MODEL --seed {seed}`"
        )


@bench_app.command("step")
def bench_step(
    model: list[str] = typer.Option(
        None, "--model", help="Only this model (repeatable); default: every model of the profile."
    ),
    steps: int = typer.Option(20, min=1, help="Timed steps (and as many profiled)."),
    warmup: int = typer.Option(3, min=0, help="Untimed steps first."),
    top: int = typer.Option(12, min=1, help="Operators listed by self CPU time."),
    params: Path = ParamsOpt,
    profile: str | None = ProfileOpt,
    data_root: Path | None = ProfileDataOpt,
    as_json: bool = JsonOpt,
) -> None:
    """Where a training step's time goes, per model: batching, forward, backward, optimiser;
    the forward time of each part of the network; the top operators (torch.profiler). On the
    profile's training views (its batch size and cloud)."""
    from l2g.bench import bench_step as run
    from l2g.dataset import DataSet

    cfg = _config(params, profile)
    data_root, _ = _roots(cfg, data_root)
    names = [_model(m) for m in model] if model else [*cfg.train.models, *cfg.train.deco_models]
    DataSet(data_root / "synthetic").read_manifest()
    _device(cfg.train.device, "train.device")
    result = run(cfg, names, data_root, steps=steps, warmup=warmup, top=top, progress=True)
    if as_json:
        typer.echo(json.dumps(result))
        return
    for name, r in result.items():
        phases = ", ".join(f"{k} {v:.1f}" for k, v in r["phases_ms"].items())
        parts = ", ".join(f"{k} {v:.1f}" for k, v in r["forward_parts_ms"].items())
        typer.echo(
            f"{name} (batch {r['batch_size']} of {r['points']} points, {r['threads']} threads, "
            f"weights {r['weights']}): {r['step_ms']:.1f} ms a step ({phases} ms); forward by "
            f"part: {parts} ms"
        )
        for op in r["top_ops"]:
            typer.echo(
                f"  {op['op']:<32} {100 * op['self_share']:5.1f}%  "
                f"{op['self_ms_per_step']:7.1f} ms a step  {op['calls_per_step']:.0f} calls"
            )


# ------------------------------------------------------------------ models


@app.command("train")
def train_cmd(
    model: str = ModelArg,
    seed: int = SeedOpt,
    params: Path = ParamsOpt,
    profile: str | None = ProfileOpt,
    data_root: Path | None = ProfileDataOpt,
    reports_root: Path | None = ReportsOpt,
) -> None:
    """Train a model (the DVC stage train@MODEL-SEED); resumes an interrupted run."""
    from l2g.dataset import DataSet
    from l2g.pipeline import pretrained_path, train_stage

    model = _model(model)
    cfg = _config(params, profile)
    data_root, reports_root = _roots(cfg, data_root, reports_root)
    DataSet(data_root / "synthetic").read_manifest()  # before the run's folder is made
    if MODELS[model][2] == "pretrained":
        from l2g.build import deco_config
        from l2g.pretrain import load_pretrained

        try:
            load_pretrained(pretrained_path(data_root), deco_config(cfg.model))
        except ValueError as err:
            fail(f"{model} starts from pretrained DeCo weights: {err}")
    _device(cfg.train.device, "train.device")
    report = train_stage(cfg, model, seed, data_root, reports_root)
    typer.echo(json.dumps({k: report[k] for k in ("model", "seed", "steps", "seconds")}))


@app.command("budget")
def budget_cmd(
    models: list[str] = typer.Option(
        [], "--model", help="Only this model (repeatable; default: budget.models)."
    ),
    settings: list[str] = typer.Option(
        [], "--setting", help="Only this setting of budget.settings (repeatable; default: all)."
    ),
    seconds: float | None = typer.Option(
        None, "--seconds", min=0.001, help="Training seconds per run (default: budget.seconds)."
    ),
    force: bool = typer.Option(False, "--force", help="Run again what has finished."),
    report_only: bool = typer.Option(
        False, "--report-only", help="Only rewrite budget.md and the PNGs from finished runs."
    ),
    params: Path = ParamsOpt,
    profile: str | None = ProfileOpt,
    data_root: Path | None = ProfileDataOpt,
    reports_root: Path | None = ReportsOpt,
    workers: int | None = WorkersOpt,
) -> None:
    """The budget study on the validation objects (l2g/budget.py): each model under each
    setting trained for a fixed time, validation curves against training seconds, then
    <reports>/budget.md and one PNG per model. Finished runs are kept and reused."""
    import dataclasses

    from l2g.budget import budget_run, runs, write_report
    from l2g.dataset import DataSet
    from l2g.pipeline import project_root
    from l2g.tracking import Tracker, git_commit

    cfg = _config(params, profile)
    if seconds is not None:
        cfg = dataclasses.replace(cfg, budget=dataclasses.replace(cfg.budget, seconds=seconds))
    data_root, reports_root = _roots(cfg, data_root, reports_root)
    todo = runs(cfg, [_model(m) for m in models], settings)
    if not report_only:
        DataSet(data_root / "synthetic").read_manifest()
        _device(cfg.train.device, "train.device")
        tracker = Tracker(root=project_root(reports_root))
        for model, name, setting in todo:
            try:
                run = budget_run(
                    cfg, model, name, setting, data_root, reports_root, tracker,
                    _workers(workers), force=force,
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
    from l2g.bench import run_checkpoint
    from l2g.dataset import DataSet
    from l2g.pipeline import TEST_SETS, evaluate_stage

    model = _model(model)
    cfg = _config(params, profile)
    data_root, reports_root = _roots(cfg, data_root, reports_root)
    checkpoint = run_checkpoint(data_root, model, seed)
    if not checkpoint.is_file():
        overlay = "" if profile is None else f" --profile {profile}"
        fail(
            f"{checkpoint}: no checkpoint of {model} seed {seed}; train it first: "
            f"`l2g-exp train {model} --seed {seed}{overlay}`"
        )
    for test_set in TEST_SETS:  # both, before minutes are spent on the first
        DataSet(data_root / test_set).read_manifest()
    _device(cfg.train.device, "train.device")
    out = evaluate_stage(cfg, model, seed, data_root, reports_root, _workers(workers))
    for test_set, s in out.items():
        typer.echo(f"{test_set}: sim success {s['sim_success']}, rule success {s['rule_success']}")


@app.command("score")
def score_cmd(
    predictions: Path = typer.Argument(
        ..., help="A folder of <object>_v<view>.npz files: centres, quaternions_wxyz, scores."
    ),
    name: str = typer.Option(..., "--name", help="The method's name: its row in the tables."),
    set_name: str = typer.Option(
        "synthetic", "--set", help="The set whose views they are (synthetic, external, yours)."
    ),
    split: str = typer.Option("test", "--split", help="The set's split: test (or val)."),
    params: Path = ParamsOpt,
    profile: str | None = ProfileOpt,
    data_root: Path | None = ProfileDataOpt,
    reports_root: Path | None = ReportsOpt,
    workers: int | None = WorkersOpt,
) -> None:
    """Score any method's grasps with the evaluate stage's metrics (l2g/score.py): every
    grasp simulated and matched to the annotations of the set's `split` views (the profile's
    evaluate settings: its views per object, k levels, match tests). Writes
    <reports>/metrics/scored.NAME-SET.json (a row of the tables at the next report) and an
    MLflow run score-NAME-SET in the experiment "main", tagged stage=score."""
    from dataclasses import asdict

    from l2g.config import MODELS
    from l2g.dataset import DatasetError
    from l2g.io import write_json
    from l2g.pipeline import _flat_metrics, project_root
    from l2g.score import ScoreError, score_set
    from l2g.tracking import Tracker, git_commit

    if not SET_NAME.fullmatch(name) or name.split("-")[0].split(".")[0] in MODELS:
        fail(
            f"--name {name!r}: a plain name (letters, digits, - and _) that is not one of the "
            f"suite's models {sorted(MODELS)}, whose runs' files it would mix with"
        )
    if not SET_NAME.fullmatch(set_name):
        fail(f"--set {set_name!r}: a set's folder name under --data-root")
    if split not in ("test", "val"):
        fail(f"--split {split!r}: test or val")
    cfg = _config(params, profile)
    data_root, reports_root = _roots(cfg, data_root, reports_root)
    ecfg = cfg.evaluate
    try:
        summary, rows = score_set(
            predictions, data_root, set_name, ecfg, cfg.train.visible_radius, split,
            _workers(workers), progress=True,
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
    tracker.log_metrics(run_id, _flat_metrics(summary, set_name))
    tracker.log_artifact(run_id, path, "metrics")
    tracker.finish(run_id)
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
    from l2g.checkpoints import model_from_checkpoint
    from l2g.dataset import DatasetError
    from l2g.device import flush_denormal_arithmetic
    from l2g.evaluate import Predictor, evaluate_set

    cfg = _config(params, profile)
    data_root, _ = _roots(cfg, data_root)
    ecfg = cfg.evaluate
    device = _device(cfg.train.device, "train.device")
    flush_denormal_arithmetic()
    try:
        net, model_cfg, payload = model_from_checkpoint(checkpoint, None, device)
        predictor = Predictor(
            net, model_cfg, ecfg.score_min, ecfg.max_width, device, proposal_cap=ecfg.proposal_cap
        )
        summary, _, _ = evaluate_set(
            predictor, data_root, "synthetic", ecfg, cfg.train.visible_radius,
            _workers(workers), split="val",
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
    from l2g.pipeline import report_stage

    cfg = _config(params, profile)
    reports = cfg.paths.reports_root
    if not any((reports / "metrics").glob("*.json")):
        fail(
            f"{reports / 'metrics'}: no metrics to report; evaluate a model first "
            "(`l2g-exp evaluate l2g`) or run the pipeline (`dvc repro`)"
        )
    report_stage(cfg, reports, cfg.paths.data_root)
    typer.echo(f"wrote {reports / 'tables.md'}, tables.csv, claims.md, figures/")


@app.command("predict")
def predict_cmd(
    cloud: Path = typer.Argument(..., help="A point cloud: .ply, .pcd, .npy (P, 3) or .xyz."),
    model: str = typer.Option(
        "l2g-0", "--model", help="A checkpoint.pt, a run folder, or a run name in data/runs/."
    ),
    camera_frame: bool = typer.Option(
        False,
        "--camera-frame",
        help="The cloud is in a camera frame: find the table plane by RANSAC first.",
    ),
    out: Path | None = typer.Option(
        None,
        "--out",
        help="Output prefix for .npz and .json, or a folder for <cloud>.grasps.* (default: "
        "next to the cloud).",
    ),
    rrd: Path | None = typer.Option(None, "--rrd", help="Also write a Rerun recording (.rrd)."),
    score_min: float = typer.Option(
        0.5, "--score-min", help="Keep grasps scoring at least this, in [0, 1]."
    ),
    pregrasp_distance: float = typer.Option(
        0.10,
        "--pregrasp-distance",
        help="Metres back along the gripper's +Z (it approaches along -Z) for the pre-grasp.",
    ),
    device: str = typer.Option("auto", help="auto | cpu | cuda | cuda:N."),
    seed: int = typer.Option(0, help="Seed of the resampling and of RANSAC."),
    data_root: Path = DataRootOpt,
) -> None:
    """Propose 6-DOF grasps for your own point cloud (metres)."""
    from l2g.checkpoints import CheckpointError
    from l2g.cloud_io import CloudError
    from l2g.planner import (
        check_output,
        check_settings,
        load_predictor,
        no_grasp_message,
        output_prefix,
        plan,
        write_plan,
    )
    from l2g.recording import RecordingError
    from l2g.viewer import record_plan_json

    try:
        check_settings(score_min, pregrasp_distance, seed)
        if rrd is not None:
            if rrd.suffix.lower() != ".rrd":
                raise ValueError(f"--rrd {rrd}: a Rerun recording's name ends in .rrd")
            check_output(rrd, "--rrd")
        if not cloud.is_file():
            what = "a folder" if cloud.is_dir() else "no such file"
            raise CloudError(f"{cloud}: {what}; give a point cloud file (.ply, .pcd, .npy, .xyz)")
        prefix = output_prefix(cloud, out)
        predictor = load_predictor(model, device, data_root)
        result = plan(predictor, cloud, camera_frame, seed, score_min)
        npz, js = write_plan(result, prefix, pregrasp_distance)
        recording = None if rrd is None else record_plan_json(js, rrd)
    except (CloudError, CheckpointError, RecordingError, ValueError) as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    except OSError as err:
        typer.echo(f"error: cannot write {err.filename or 'the output'}: {err.strerror}", err=True)
        raise typer.Exit(2) from None
    n = len(result.prediction.scores)
    typer.echo(
        f"{n} grasps in {1000 * result.prediction.seconds:.1f} ms -> {npz}, {js}"
        + (" (poses in the table and the camera frame)" if camera_frame else "")
    )
    message = no_grasp_message(result)
    if message:
        typer.echo(message)
    if recording is not None:
        typer.echo(f"recording -> {recording} (l2g-exp view {recording})")


@app.command("repro")
def repro_cmd(
    profile: str = typer.Option(
        "default", "--profile", help="default, smoke, cpu-full, paper, or a profile's path."
    ),
    params: Path = ParamsOpt,
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the DVC command only."),
) -> None:
    """Run the whole pipeline on a profile: `dvc repro` for the default (data/, reports/);
    for another, a DVC experiment (`dvc exp run` with the profile's keys as -S overrides)
    that writes only the profile's own folders (data/profiles/NAME, reports/profiles/NAME,
    where its params.yaml and dvc.lock are kept too) and leaves the workspace's params.yaml
    and dvc.lock as they were; `dvc exp show` lists it. Prints where the results are."""
    from l2g.repro import repro_command, run_profile, where_results_are

    try:
        cmd = repro_command(params, profile)
    except ConfigError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    typer.echo(" ".join(cmd))
    if dry_run:
        return
    try:
        code, results = run_profile(params, profile)
    except ConfigError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    if code:
        raise typer.Exit(code)
    for line in where_results_are(params.resolve().parent, results):
        typer.echo(line)


@app.command("ui")
def ui_cmd(
    port: int = typer.Option(5000, min=1, max=65535, help="Port on 127.0.0.1."),
    host: str = typer.Option("127.0.0.1", help="Interface to listen on."),
) -> None:
    """Start the MLflow dashboard over the project's store (mlflow.db, mlartifacts/); prints
    the URL once the server answers; Ctrl-C (or SIGTERM) stops the server and its children."""
    from l2g.dashboard import DashboardError, serve

    try:
        code = serve(host, port, echo=typer.echo)
    except DashboardError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    raise typer.Exit(code)


@app.command("view")
def view_cmd(
    recording: Path = typer.Argument(
        ..., help="A .rrd file (e.g. in reports/recordings/) or the .json of `l2g-exp predict`."
    ),
    web: bool = typer.Option(
        False,
        "--web",
        help="Serve Rerun's web viewer on 127.0.0.1 (no display needed) until Ctrl-C, instead "
        "of opening the native viewer.",
    ),
    port: int | None = typer.Option(
        None, "--port", help="With --web: the viewer page's port (default 9090; 0: any free)."
    ),
    grpc_port: int | None = typer.Option(
        None,
        "--grpc-port",
        help="With --web: the port the page reads the recording from (default 9876; 0: free).",
    ),
) -> None:
    """Open a Rerun recording, or predict's grasps, in the Rerun viewer (native or --web)."""
    from l2g.recording import RecordingError
    from l2g.viewer import GRPC_PORT, WEB_HOST, WEB_PORT, open_native, serve_web

    if not web and (port is not None or grpc_port is not None):
        typer.echo("error: --port and --grpc-port are options of --web", err=True)
        raise typer.Exit(2)

    def ready(url: str, page: int, grpc: int) -> None:
        typer.echo(
            f"Rerun web viewer with {recording}, on {WEB_HOST} only: open\n  {url}\nin a "
            f"browser (from another machine, first: ssh -L {page}:{WEB_HOST}:{page} "
            f"-L {grpc}:{WEB_HOST}:{grpc} THIS_HOST). Ctrl-C stops it."
        )

    try:
        if web:
            serve_web(recording, WEB_PORT if port is None else port,
                      GRPC_PORT if grpc_port is None else grpc_port, ready)  # fmt: skip
            typer.echo("stopped the Rerun web viewer")
            return
        rrd = open_native(recording)
    except (RecordingError, ValueError) as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    typer.echo(
        f"opened {recording} in the Rerun viewer" + ("" if rrd == recording else f" (as {rrd})")
    )
