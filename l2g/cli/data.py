"""`l2g-exp data ...`: the data stages (objects, render, annotate) as the DVC stages run
them, importing a user's meshes or the authors' released data, exporting a set, stats."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from l2g.cli.common import (
    SET_NAME,
    DataRootOpt,
    JsonOpt,
    ParamsOpt,
    ProfileDataOpt,
    ProfileOpt,
    ReportsOpt,
    WorkersOpt,
    data_app,
    fail,
    flag,
    read_config,
    roots_of,
    worker_count,
)

RESERVED_FOLDERS = ("runs", "eval", "cache", "pretrain", "profiles")  # data/'s own folders


def _data_stage(
    stage: str,
    set_name: str,
    params: Path,
    profile: str | None,
    data_root: Path | None,
    reports_root: Path | None,
    workers: int | None,
) -> None:
    if not SET_NAME.fullmatch(set_name):
        fail(f"SET {set_name!r}: a set's folder name under --data-root (letters, digits, - and _)")
    cfg = read_config(params, profile)
    data_root, reports_root = roots_of(cfg, data_root, reports_root)
    from l2g.data.dataset import DatasetError
    from l2g.pipeline.data import run_data_stage

    try:
        report = run_data_stage(
            stage,
            set_name,
            cfg,
            data_root,
            reports_root,
            workers=worker_count(workers),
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


def check_new_set_name(name: str) -> None:
    """A new set's --name: a plain folder name under --data-root, not a built-in set or one
    of data/'s own folders (one exit-2 line otherwise)."""
    from l2g.pipeline.common import DATA_SETS

    if not SET_NAME.fullmatch(name):
        fail(
            f"--name {name!r}: a set's name is its folder under --data-root: letters, digits, "
            "'-' and '_', starting with a letter or digit"
        )
    if name in DATA_SETS or name in RESERVED_FOLDERS:
        fail(f"--name {name}: a built-in set or folder of data/; choose another name")


@data_app.command("import")
def data_import(
    mesh_dir: Path = typer.Argument(
        ..., metavar="DIR", help="A directory of .obj/.stl/.ply meshes."
    ),
    name: str = typer.Option(..., "--name", metavar="NAME", help="The set's name: data/NAME/."),
    scale: float | None = typer.Option(
        None, "--scale", metavar="X", help="Multiply vertices by this (e.g. 0.001 for mm)."
    ),
    params: Path = ParamsOpt,
    profile: str | None = ProfileOpt,
    data_root: Path | None = ProfileDataOpt,
    reports_root: Path | None = ReportsOpt,
    workers: int | None = WorkersOpt,
) -> None:
    """Import your meshes as a set (resting poses as for the external set); then run
    `l2g-exp data render NAME` and `l2g-exp data annotate NAME`."""
    check_new_set_name(name)
    if scale is not None and not scale > 0:
        fail(f"--scale {scale}: must be > 0 (0.001 for meshes in millimetres)")
    if not mesh_dir.is_dir():
        what = "a file" if mesh_dir.exists() else "nothing there"
        fail(f"{mesh_dir}: not a directory ({what}); pass the folder of your meshes")
    cfg = read_config(params, profile)
    data_root, reports_root = roots_of(cfg, data_root, reports_root)
    from l2g.io import write_json
    from l2g.pipeline.common import skipped_line
    from l2g.pipeline.objects import import_meshes

    try:
        report = import_meshes(
            mesh_dir, data_root / name, cfg.objects.external, scale, worker_count(workers)
        )
    except ValueError as err:
        fail(str(err))
    write_json(reports_root / "data" / f"objects-{name}.json", report)
    typer.echo(
        f"{report['objects']} objects in {data_root / name}; {len(report['skipped'])} skipped"
    )
    for skip in report["skipped"]:
        typer.echo(f"  skipped {skipped_line(skip)}")
    if not report["objects"]:
        fail(
            f"{mesh_dir}: no object imported, every mesh was skipped (the reasons above and in "
            f"{reports_root / 'data' / f'objects-{name}.json'}); nothing to render"
        )


@data_app.command("import-released")
def data_import_released(
    path: Path = typer.Argument(
        ..., metavar="DIR", help="A released data folder (ShapeNetSem-8, YCB-8, ...)."
    ),
    name: str = typer.Option(..., "--name", metavar="NAME", help="The set's name: data/NAME/."),
    resolution: int = typer.Option(
        224,
        "--resolution",
        metavar="PX",
        min=0,
        help="Depth maps resized to this square, as the authors' "
        "loader (224); 0 keeps each map's own size.",
    ),
    val_share: float = typer.Option(
        0.1,
        "--val-share",
        metavar="X",
        min=0.0,
        max=0.5,
        help="Share of the training list held out as validation objects (the release has none).",
    ),
    test_only: bool = flag(
        "test-only", "Every listed shape a test object (a set only tested on: YCB-76)."
    ),
    crop: bool = typer.Option(
        True,
        "--crop/--no-crop",
        help="Crop the model input to L2G's workspace; --no-crop feeds the cloud whole, as "
        "L2G's YCB76_Data does.",
    ),
    params: Path = ParamsOpt,
    profile: str | None = ProfileOpt,
    data_root: Path | None = ProfileDataOpt,
    reports_root: Path | None = ReportsOpt,
) -> None:
    """Read the released benchmark's layout (l2g/data/released.py) into a set of the suite:
    depth back-projected as the authors' loader, candidates and labels, URDFs and meshes.
    Then `l2g-exp score` or the evaluate stage run on it like any set."""
    check_new_set_name(name)
    cfg = read_config(params, profile)
    data_root, reports_root = roots_of(cfg, data_root, reports_root)
    from l2g.data.released import ReleasedError, import_released
    from l2g.io import write_json

    try:
        report = import_released(path, data_root / name, resolution, val_share, test_only, crop)
    except ReleasedError as err:
        fail(str(err))
    write_json(reports_root / "data" / f"objects-{name}.json", report)
    typer.echo(
        f"{report['objects']} objects in {data_root / name} ({report['splits']}); "
        f"{len(report['skipped'])} skipped"
    )
    for skip in report["skipped"]:
        typer.echo(f"  skipped {skip['id']}: {skip['reason']}")
    if not report["objects"]:
        fail(
            f"{path}: no shape imported, every listed one was skipped (the reasons above and in "
            f"{reports_root / 'data' / f'objects-{name}.json'})"
        )


@data_app.command("export-released")
def data_export_released(
    set_name: str = typer.Argument(..., metavar="SET", help="A set of the suite."),
    path: Path = typer.Argument(
        ..., metavar="DIR", help="The folder to write the released layout into."
    ),
    params: Path = ParamsOpt,
    profile: str | None = ProfileOpt,
    data_root: Path | None = ProfileDataOpt,
) -> None:
    """Write a set in the released benchmark's layout (depth maps, CameraInfo, candidates
    with centres as the authors' evaluator reads them, without the simulator's 15 mm offset,
    labels, URDFs, split lists of bare ids), for the authors' code."""
    if not SET_NAME.fullmatch(set_name):
        fail(f"SET {set_name!r}: a set's folder name under --data-root")
    if path.exists() and any(path.iterdir()):
        fail(f"{path}: not empty; export into a new folder")
    cfg = read_config(params, profile)
    data_root, _ = roots_of(cfg, data_root)
    from l2g.data.dataset import DatasetError
    from l2g.data.released import ReleasedError, export_released

    try:
        report = export_released(data_root / set_name, path)
    except (ReleasedError, DatasetError) as err:
        fail(str(err))
    typer.echo(f"{report['objects']} objects of {set_name} -> {path} ({report['splits']})")


@data_app.command("stats")
def data_stats(data_root: Path = DataRootOpt, as_json: bool = JsonOpt) -> None:
    """Objects, views, candidates, outcome histogram and positive rate per category."""
    from l2g.pipeline.data import data_stats as compute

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
