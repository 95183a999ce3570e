"""What every `l2g-exp` command shares: the command group that turns every error into one
line, the Typer apps, the options, and the helpers that read a profile, a model, a device and
the worker count.

Nothing here, nor in the command modules, imports more than typer at import time: a command
checks its options first (most of them through click, before its function runs) and imports
what its work needs (the config, numpy, torch, MLflow) after, so that a wrong option is
answered in well under a second. The help is click's plain layout (typer's rich one wraps the
help text into a narrow column and cuts long words), which keeps every line within 80
columns and shows each flag as `--flag / --no-flag`."""

from __future__ import annotations

import importlib
import os
import re
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

import typer
from typer.core import TyperGroup

from l2g.errors import is_user_error  # the error classes by name: imports nothing else

if TYPE_CHECKING:
    from l2g.config import Config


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
# The profiles in profiles/ beside params.yaml (tests/test_cli.py keeps the list true); the
# default is params.yaml itself.
PROFILES = ("smoke", "cpu-full", "paper", "released")
DEVICE = re.compile(r"auto|cpu|cuda(:[0-9]+)?")  # a device setting, before torch is asked
app = typer.Typer(
    cls=OneLineErrors,
    help="L2G reproducibility suite: data, training, evaluation, reports.",
    no_args_is_help=True,
    add_completion=False,
    rich_markup_mode=None,
)
data_app = typer.Typer(
    help="Create grasp data: objects -> render -> annotate.",
    no_args_is_help=True,
    rich_markup_mode=None,
)
bench_app = typer.Typer(
    help="Benchmarks that print measured figures.", no_args_is_help=True, rich_markup_mode=None
)


@app.callback()
def _global_options(
    ray_address: str | None = typer.Option(
        None,
        "--ray-address",
        metavar="HOST:PORT",
        help="The Ray cluster to run on where the profile's workers.backend is ray (sets "
        "$RAY_ADDRESS, which Ray reads, for this command and the stages it runs; without "
        "it: $RAY_ADDRESS, else a local Ray with the worker count of CPUs).",
    ),
) -> None:
    """The options before any command: `l2g-exp --ray-address HOST:PORT data annotate ...`."""
    if ray_address:
        os.environ["RAY_ADDRESS"] = ray_address


app.add_typer(data_app, name="data")
app.add_typer(bench_app, name="bench")


def flag(name: str, help: str) -> typer.models.OptionInfo:
    """A boolean option, off by default, shown and accepted as `--name / --no-name`."""
    return typer.Option(False, f"--{name}/--no-{name}", help=help)


ParamsOpt = typer.Option(
    Path("params.yaml"), "--params", metavar="FILE", help="The default profile's params."
)
PROFILE_HELP = (
    f"A profile over --params: {', '.join(PROFILES)} (profiles/NAME.yaml) or a .yaml path"
)
ProfileOpt = typer.Option(None, "--profile", metavar="NAME", help=f"{PROFILE_HELP}.")
DataRootOpt = typer.Option(
    Path("data"), "--data-root", file_okay=False, metavar="DIR", help="Where the data sets live."
)
ProfileDataOpt = typer.Option(
    None,
    "--data-root",
    file_okay=False,
    metavar="DIR",
    help="Where the data sets live (default: the profile's paths.data).",
)
ReportsOpt = typer.Option(
    None,
    "--reports-root",
    file_okay=False,
    metavar="DIR",
    help="Where reports are written (default: the profile's paths.reports).",
)
WorkersOpt = typer.Option(
    None,
    "--workers",
    min=1,
    metavar="N",
    help="Worker processes (default: $L2G_WORKERS, else one per core).",
)
JsonOpt = flag("json", "Print one JSON object on stdout.")
ModelArg = typer.Argument(
    "l2g",
    metavar="MODEL",
    help="l2g (the default), l2g_deco, l2g_deco_scratch, gpnet or gpnet_deco.",
)
SeedOpt = typer.Option(0, "--seed", min=0, metavar="N", help="The training seed.")


def read_config(params: Path, profile: str | None) -> Config:
    """params.yaml with the profile overlaid; a missing or malformed file or a bad key is a
    one-line error naming the file. The command's per-object work then runs on the
    profile's workers.backend."""
    from l2g.config import ConfigError
    from l2g.params import load_config, profile_path
    from l2g.workers.pool import use_backend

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
        config = load_config(params, profile)
    except ConfigError as err:
        fail(str(err))
    use_backend(config.workers.backend)
    return config


def check_model(name: str) -> str:
    """A model's name, checked against l2g.config.MODELS."""
    from l2g.config import MODELS

    if name not in MODELS:
        fail(f"unknown model {name!r}: one of {', '.join(MODELS)}")
    return name


def check_device(spec: str, source: str) -> str:
    """A device setting's form (auto, cpu, cuda or cuda:N), checked without torch; whether
    this machine has that device is `device_of`'s question."""
    if not DEVICE.fullmatch(spec):
        fail(f"{source} {spec}: not a device (auto, cpu, cuda or cuda:N)")
    return spec


def worker_count(workers: int | None) -> int:
    """--workers, else $L2G_WORKERS, else one per core."""
    from l2g.workers.pool import default_workers

    if workers is not None:
        return workers
    try:
        return default_workers()
    except ValueError as err:
        fail(str(err))


def device_of(spec: str, source: str):  # -> torch.device, torch imported only here
    """The torch device of `spec` (auto | cpu | cuda | cuda:N) from the setting `source`."""
    check_device(spec, source)
    from l2g.device import resolve_device

    try:
        return resolve_device(spec)
    except ValueError:
        fail(f"{source} {spec}: no CUDA device on this machine (use cpu, or auto)")
    except RuntimeError:
        fail(f"{source} {spec}: not a device (auto, cpu, cuda or cuda:N)")


def roots_of(cfg, data_root: Path | None, reports_root: Path | None = None) -> tuple[Path, Path]:
    """--data-root / --reports-root, else the profile's own folders (its paths)."""
    return data_root or cfg.paths.data_root, reports_root or cfg.paths.reports_root
