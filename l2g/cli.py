"""The `l2g-exp` command line. Every command calls the same l2g.pipeline functions as the
DVC stages, so `l2g-exp data render synthetic` and `dvc repro render@synthetic` are the
same code."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from l2g.config import ConfigError, load_config
from l2g.workers import default_workers

app = typer.Typer(help="L2G reproducibility suite: data, training, evaluation, reports.",
                  no_args_is_help=True, add_completion=False)
data_app = typer.Typer(help="Create grasp data: objects -> render -> annotate.", no_args_is_help=True)
bench_app = typer.Typer(help="Benchmarks that print measured figures.", no_args_is_help=True)
app.add_typer(data_app, name="data")
app.add_typer(bench_app, name="bench")

ParamsOpt = typer.Option(Path("params.yaml"), "--params", help="The default profile.")
ProfileOpt = typer.Option(None, "--profile", help="Overlay: a name in profiles/ or a path.")
DataRootOpt = typer.Option(Path("data"), "--data-root", help="Where the data sets live.")
ReportsOpt = typer.Option(Path("reports"), "--reports-root", help="Where reports are written.")
WorkersOpt = typer.Option(None, "--workers", help="Worker processes (default: one per core).")
JsonOpt = typer.Option(False, "--json", help="Print one JSON object on stdout.")


def _config(params: Path, profile: Optional[str]):
    try:
        return load_config(params, profile)
    except ConfigError as err:
        raise typer.BadParameter(str(err)) from None


def _data_stage(stage: str, set_name: str, params: Path, profile: Optional[str],
                data_root: Path, reports_root: Path, workers: Optional[int]) -> None:
    from l2g.dataset import DatasetError
    from l2g.pipeline import run_data_stage

    try:
        report = run_data_stage(stage, set_name, _config(params, profile), data_root, reports_root,
                                workers=workers or default_workers())
    except (DatasetError, ValueError) as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    typer.echo(json.dumps({k: v for k, v in report.items() if k != "categories"}, indent=2))


@data_app.command("objects")
def data_objects(set_name: str = typer.Argument(..., metavar="SET", help="synthetic | external"),
                 params: Path = ParamsOpt, profile: Optional[str] = ProfileOpt,
                 data_root: Path = DataRootOpt, reports_root: Path = ReportsOpt,
                 workers: Optional[int] = WorkersOpt) -> None:
    """Build a set's objects: meshes, collision parts, URDFs and the manifest."""
    _data_stage("objects", set_name, params, profile, data_root, reports_root, workers)


@data_app.command("render")
def data_render(set_name: str = typer.Argument(..., metavar="SET"), params: Path = ParamsOpt,
                profile: Optional[str] = ProfileOpt, data_root: Path = DataRootOpt,
                reports_root: Path = ReportsOpt, workers: Optional[int] = WorkersOpt) -> None:
    """Render partial point clouds of every object of a set."""
    _data_stage("render", set_name, params, profile, data_root, reports_root, workers)


@data_app.command("annotate")
def data_annotate(set_name: str = typer.Argument(..., metavar="SET"), params: Path = ParamsOpt,
                  profile: Optional[str] = ProfileOpt, data_root: Path = DataRootOpt,
                  reports_root: Path = ReportsOpt, workers: Optional[int] = WorkersOpt) -> None:
    """Sample antipodal candidates and label each in the simulator."""
    _data_stage("annotate", set_name, params, profile, data_root, reports_root, workers)


@data_app.command("stats")
def data_stats(data_root: Path = DataRootOpt, as_json: bool = JsonOpt) -> None:
    """Objects, views, candidates, outcome histogram and positive rate per category."""
    from l2g.pipeline import data_stats as compute

    stats = compute(data_root)
    if as_json:
        typer.echo(json.dumps(stats))
        return
    if not stats["sets"]:
        typer.echo(f"no data sets under {data_root}/ (run `dvc repro` or `l2g-exp data objects`)")
    for name, s in stats["sets"].items():
        rate = "-" if s["positive_rate"] is None else f"{100 * s['positive_rate']:.1f}%"
        typer.echo(f"{name}: {s['objects']} objects {s['splits']}, {s['views']} views, "
                   f"{s['grasps']} grasps, positive {rate}, skipped {s['skipped']}")
        for cat, c in s["categories"].items():
            typer.echo(f"  {cat:<14} {c['objects']:>4} objects {c['grasps']:>8} grasps "
                       f"positive {100 * c['positive_rate']:5.1f}%  {c['outcomes']}")


def main() -> None:
    app()
