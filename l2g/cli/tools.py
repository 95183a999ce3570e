"""A user's commands around the stages: predict (the grasp planner on one's own cloud), repro
(the whole chain on a profile), ui (the MLflow dashboard) and view (the Rerun viewer)."""

from __future__ import annotations

from pathlib import Path

import typer

from l2g.cli.common import (
    ConfigError,
    DataRootOpt,
    ParamsOpt,
    app,
)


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
    from l2g.data.cloud_io import CloudError
    from l2g.evaluation.planner import (
        check_output,
        check_settings,
        load_predictor,
        no_grasp_message,
        output_prefix,
        plan,
        write_plan,
    )
    from l2g.tracking.recording import RecordingError
    from l2g.tracking.viewer import record_plan_json
    from l2g.training.checkpoints import CheckpointError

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
    from l2g.tracking.dashboard import DashboardError, serve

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
    from l2g.tracking.recording import RecordingError
    from l2g.tracking.viewer import GRPC_PORT, WEB_HOST, WEB_PORT, open_native, serve_web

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
