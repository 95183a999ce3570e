"""A user's commands around the stages: predict (the grasp planner on one's own cloud), repro
(the whole chain on a profile), ui (the MLflow dashboard) and view (the Rerun viewer)."""

from __future__ import annotations

from pathlib import Path

import typer

from l2g.cli.common import (
    DEVICE,
    PROFILES,
    ParamsOpt,
    ProfileDataOpt,
    ProfileOpt,
    app,
    fail,
    flag,
    read_config,
)
from l2g.cli.runs import find_checkpoint

SCORE_HINT_CUT = 0.03  # m: a cloud whose lowest point is this far above z = 0 is not resting
# on the table of the table frame (the training views' objects stand on it)


def check_predict_options(score_min: float, pregrasp_distance: float, seed: int, device: str,
                          rrd: Path | None) -> None:  # fmt: skip
    """predict's options, before anything heavy is imported (the messages of
    l2g.evaluation.planner.check_settings and check_device)."""
    if not 0.0 <= score_min <= 1.0:
        fail(f"--score-min {score_min}: scores are in [0, 1]")
    if not 0.0 <= pregrasp_distance < float("inf"):
        fail(f"--pregrasp-distance {pregrasp_distance}: metres, >= 0")
    if seed < 0:
        fail(f"--seed {seed}: a seed is a number >= 0")
    if not DEVICE.fullmatch(device):
        fail(f"--device {device}: unknown device; use auto, cpu, cuda or cuda:N")
    if rrd is not None and rrd.suffix.lower() != ".rrd":
        fail(f"--rrd {rrd}: a Rerun recording's name ends in .rrd")


def no_grasp_hint(result, gpnet: bool) -> str | None:
    """What to tell a user whose plan kept no grasp; None when it kept some. A threshold to
    lower where some grasp scored below it (planner.no_grasp_message); where none was
    proposed at all, the check of the cloud's frame and units only when the cloud the model saw
    looks off (its lowest point well above the table, or an object under 1 cm), else what
    left no grasp: GPNet's own 0.5 inside its inference, or L2G's grasps outside the gripper's
    opening or under the table."""
    import numpy as np

    from l2g.evaluation.planner import no_grasp_message

    if len(result.prediction.scores) or result.best_score is not None:
        return no_grasp_message(result)
    seen = np.asarray(result.prediction.cloud, dtype=np.float64)
    low = float(seen[:, 2].min()) if len(seen) else 0.0
    size = float(np.ptp(seen, axis=0).max()) if len(seen) else 0.0
    if low > SCORE_HINT_CUT or size < 0.01:
        frame = "camera-frame cloud: pass --camera-frame" if not result.camera_frame else "cloud"
        return (
            f"no grasp: the cloud the model saw {'floats' if low > SCORE_HINT_CUT else 'is tiny'}"
            f" (lowest point {100 * low:.1f} cm above the table, largest side {100 * size:.1f}"
            f" cm); check that it is in metres and in the table frame (z up, the object on "
            f"z = 0 near x, y = 0), or, for a {frame}"
        )
    if gpnet:
        return (
            "no grasp: GPNet kept none of its proposals; it drops those scoring under 0.5 "
            "inside its inference, so a lower --score-min finds no more (try an L2G model)"
        )
    return (
        f"no grasp: the model proposed none within the gripper's 85 mm opening above the "
        f"table (of {result.proposed} proposed)"
    )


@app.command("predict")
def predict_cmd(
    cloud: Path = typer.Argument(
        ..., metavar="CLOUD", help="A point cloud: .ply, .pcd, .npy (P, 3) or .xyz."
    ),
    model: str = typer.Option(
        "l2g-0",
        "--model",
        metavar="RUN|PATH",
        help="A run name in the profile's data folder (its runs/RUN), a run folder or a "
        "checkpoint.pt.",
    ),
    camera_frame: bool = flag(
        "camera-frame", "The cloud is in a camera frame: find the table plane by RANSAC first."
    ),
    out: Path | None = typer.Option(
        None,
        "--out",
        metavar="PATH",
        help="Output prefix for .npz and .json, or a folder for <cloud>.grasps.* (default: "
        "next to the cloud).",
    ),
    rrd: Path | None = typer.Option(
        None, "--rrd", metavar="FILE", help="Also write a Rerun recording (.rrd)."
    ),
    score_min: float = typer.Option(
        0.5, "--score-min", metavar="S", help="Keep grasps scoring at least this, in [0, 1]."
    ),
    pregrasp_distance: float = typer.Option(
        0.10,
        "--pregrasp-distance",
        metavar="M",
        help="Metres back along the gripper's +Z (it approaches along -Z) for the pre-grasp.",
    ),
    device: str = typer.Option("auto", metavar="DEVICE", help="auto | cpu | cuda | cuda:N."),
    seed: int = typer.Option(0, metavar="N", help="Seed of the resampling and of RANSAC."),
    params: Path = ParamsOpt,
    profile: str | None = ProfileOpt,
    data_root: Path | None = ProfileDataOpt,
) -> None:
    """Propose 6-DOF grasps for your own point cloud (metres)."""
    check_predict_options(score_min, pregrasp_distance, seed, device, rrd)
    if not cloud.is_file():
        what = "a folder" if cloud.is_dir() else "no such file"
        fail(f"{cloud}: {what}; give a point cloud file (.ply, .pcd, .npy, .xyz)")
    direct = (Path(model), Path(model) / "checkpoint.pt")
    checkpoint = next((path for path in direct if path.is_file()), None)
    if checkpoint is None:  # a run name: in the profile's data folder
        if data_root is None:
            if params.is_file() or profile is not None:
                data_root = read_config(params, profile).paths.data_root
            else:
                data_root = Path("data")
        checkpoint = find_checkpoint(model, data_root, profile, params)
    from l2g.data.cloud_io import CloudError
    from l2g.evaluation.planner import (
        check_output,
        load_predictor,
        output_prefix,
        plan,
        write_plan,
    )
    from l2g.models.gpnet import GPNet
    from l2g.tracking.recording import RecordingError
    from l2g.tracking.viewer import record_plan_json
    from l2g.training.checkpoints import CheckpointError

    try:
        if rrd is not None:
            check_output(rrd, "--rrd")
        prefix = output_prefix(cloud, out)
        predictor = load_predictor(str(checkpoint), device, Path("."))
        result = plan(predictor, cloud, camera_frame, seed, score_min)
        npz, js = write_plan(result, prefix, pregrasp_distance)
        recording = None if rrd is None else record_plan_json(js, rrd)
    except (CloudError, CheckpointError, RecordingError, ValueError) as err:
        fail(str(err))
    except OSError as err:
        fail(f"cannot write {err.filename or 'the output'}: {err.strerror}")
    n = len(result.prediction.scores)
    typer.echo(
        f"{n} grasps in {1000 * result.prediction.seconds:.1f} ms -> {npz}, {js}"
        + (" (poses in the table and the camera frame)" if camera_frame else "")
    )
    message = no_grasp_hint(result, isinstance(predictor.net, GPNet))
    if message:
        typer.echo(message)
    if recording is not None:
        typer.echo(f"recording -> {recording} (l2g-exp view {recording})")


@app.command("repro")
def repro_cmd(
    profile: str = typer.Option(
        "default",
        "--profile",
        metavar="NAME",
        help=f"default (params.yaml: `dvc repro`), {', '.join(PROFILES)} (profiles/NAME.yaml: a "
        "DVC experiment) or a profile's .yaml path.",
    ),
    params: Path = ParamsOpt,
    dry_run: bool = flag("dry-run", "Print the DVC command only."),
) -> None:
    """Run the whole pipeline on a profile: `dvc repro` for the default (data/, reports/);
    for another, a DVC experiment (`dvc exp run` with the profile's keys as -S overrides)
    that writes only the profile's own folders (data/profiles/NAME, reports/profiles/NAME,
    where its params.yaml and dvc.lock are kept too) and leaves the workspace's params.yaml
    and dvc.lock as they were; `dvc exp show` lists it. Prints where the results are."""
    from l2g.config import ConfigError
    from l2g.repro import repro_command, run_profile, where_results_are

    try:
        cmd = repro_command(params, profile)
    except ConfigError as err:
        fail(str(err))
    typer.echo(" ".join(cmd))
    if dry_run:
        return
    try:
        code, results = run_profile(params, profile)
    except ConfigError as err:
        fail(str(err))
    if code:
        raise typer.Exit(code)
    for line in where_results_are(params.resolve().parent, results):
        typer.echo(line)


@app.command("ui")
def ui_cmd(
    port: int = typer.Option(
        5000, min=1, max=65535, metavar="PORT", help="The port (not one browsers refuse)."
    ),
    host: str = typer.Option("127.0.0.1", metavar="HOST", help="Interface to listen on."),
    store: Path | None = typer.Option(
        None,
        "--store",
        dir_okay=False,
        metavar="FILE",
        help="An MLflow SQLite store (mlflow.db) to serve (default: $MLFLOW_TRACKING_URI, "
        "else the mlflow.db of the checkout the command runs in).",
    ),
) -> None:
    """Start the MLflow dashboard over the project's store (mlflow.db, mlartifacts/); prints
    the address once the server answers (the main runs, in MLflow's model-training view);
    Ctrl-C (or SIGTERM) stops the server and its children."""
    from l2g.tracking.dashboard import DashboardError, serve

    try:
        code = serve(host, port, echo=typer.echo, store=store)
    except DashboardError as err:
        fail(str(err))
    raise typer.Exit(code)


@app.command("view")
def view_cmd(
    recording: Path = typer.Argument(
        ...,
        metavar="FILE",
        help="A .rrd file (e.g. in reports/recordings/) or the .json of `l2g-exp predict`.",
    ),
    web: bool = flag(
        "web",
        "Serve Rerun's web viewer on 127.0.0.1 (no display needed) until Ctrl-C, instead of "
        "opening the native viewer.",
    ),
    port: int | None = typer.Option(
        None,
        "--port",
        metavar="PORT",
        help="With --web: the viewer page's port (default 9090; 0: any free).",
    ),
    grpc_port: int | None = typer.Option(
        None,
        "--grpc-port",
        metavar="PORT",
        help="With --web: the port the page reads the recording from (default 9876; 0: free).",
    ),
) -> None:
    """Open a Rerun recording, or predict's grasps, in the Rerun viewer (native or --web),
    once `rerun rrd verify` passes it."""
    from l2g.tracking.dashboard import BROWSER_BLOCKED_PORTS

    if not web and (port is not None or grpc_port is not None):
        fail("--port and --grpc-port are options of --web")
    for option, number in (("--port", port), ("--grpc-port", grpc_port)):
        if number is not None and not 0 <= number <= 65535:
            fail(f"{option} {number}: a port is a number in 1-65535 (0: any free one)")
        if number in BROWSER_BLOCKED_PORTS:
            fail(f"{option} {number}: browsers refuse that port (ERR_UNSAFE_PORT); choose another")
    from l2g.tracking.recording import RecordingError
    from l2g.tracking.viewer import GRPC_PORT, WEB_HOST, WEB_PORT, open_native, serve_web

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
        fail(str(err))
    typer.echo(
        f"opened {recording} in the Rerun viewer" + ("" if rrd == recording else f" (as {rrd})")
    )
