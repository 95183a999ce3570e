"""Looking at recordings: Rerun's web viewer served on 127.0.0.1 (`l2g-exp view FILE --web`),
and the grasps of `l2g-exp predict` (its .json) as a recording.

The web viewer is the one bundled in rerun-sdk: the `rerun` binary hosts the viewer's page
(HTML, JS, Wasm) on one port and streams the recording to the page over gRPC-web from a
second one, both bound to 127.0.0.1 only (Rerun's own default is 0.0.0.0, every interface).
The page reads the recording from the `url` query of `viewer_url`.

A plan recording (`record_grasps`) holds one cloud and its grasps in the table frame (metres, table
at z = 0, z up): gripper wireframes (`l2g.tracking.recording.gripper_lines`) coloured by score on a
fixed scale, so colours compare across files, and arrows from the pre-grasp position to the grasp,
along the approach direction (the gripper frame's -Z, REFERENCE.md).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np
import rerun as rr

from l2g.data.cloud_io import CloudError, read_cloud, transform_points
from l2g.grasp import matrix_to_quat_wxyz, top_count
from l2g.tracking.dashboard import BROWSER_BLOCKED_PORTS
from l2g.tracking.recording import (
    CLOUD_COLOUR,
    CLOUD_RADIUS,
    TOP_K,
    RecordingError,
    _recording,
    gripper_lines,
    gripper_strips,
    last_message,
    open_viewer,
    verify_rrd,
)

WEB_HOST = "127.0.0.1"  # the only interface the web viewer listens on
WEB_PORT = 9090  # the viewer's page (Rerun's default)
GRPC_PORT = 9876  # the recording, streamed to the page (Rerun's default)
START_TIMEOUT = 60.0  # s, for the server to answer on both ports
STOP_TIMEOUT = 10.0  # s, after SIGTERM before the server is killed
MIN_SERVER_MEMORY_MIB = 1024  # Rerun's default buffer; raised to 4 x the file for big files

SCORE_STOPS = np.array([0.0, 0.5, 1.0])  # scores of the colour ramp's stops
SCORE_RAMP = np.array([[215, 40, 40], [235, 150, 0], [30, 150, 60]], dtype=float)
"""(3, 3) RGB at SCORE_STOPS: red, amber, green, saturated so that every score stays visible on
the viewer's dark and light backgrounds alike."""
APPROACH_TOP_K = 10  # approach arrows for the best 10% of the grasps (at least one)
APPROACH_RADIUS = 0.0005  # m, arrow shaft radius


def score_colours(scores: np.ndarray) -> np.ndarray:
    """(G,) scores in [0, 1] -> (G, 3) RGB uint8, linear between the SCORE_RAMP stops
    (values clipped to [0, 1])."""
    s = np.clip(np.asarray(scores, dtype=np.float64).reshape(-1), 0.0, 1.0)
    rgb = [np.interp(s, SCORE_STOPS, SCORE_RAMP[:, c]) for c in range(3)]
    return np.round(np.stack(rgb, axis=-1)).astype(np.uint8)


def _plan_description(name: str, cloud_note: str, ks: Sequence[int], approach: bool) -> str:
    """The static Markdown text that explains a plan recording."""
    marks = np.linspace(0.0, 1.0, 5)
    swatch = "\n".join(
        f"- `#{r:02x}{g:02x}{b:02x}` score {s:.2f}"
        for s, (r, g, b) in zip(marks, score_colours(marks).tolist(), strict=True)
    )
    levels = ", ".join(f"`grasps/top_{k:03d}`" for k in ks)
    arrows = (
        f"- `approach`: for the best {APPROACH_TOP_K}% of the grasps, an arrow from the "
        "pre-grasp position to the grasp centre: the direction the gripper moves in (its "
        "frame's -Z).\n"
        if approach
        else ""
    )
    return f"""# Grasps for {name}

Table frame: metres, table at z = 0, z up.

- `cloud`: {cloud_note}.
- {levels}: the best k% of the grasps by score (at least one), as gripper wireframes:
  fingers from the fingertips to the palm, and a stem above the palm (the gripper approaches
  along the stem, towards the fingertips). Each level contains the ones before it: toggle
  them with their eye icons in the blueprint panel. Hover a grasp for its rank and score.
{arrows}
Colours, by score (a fixed scale, the same in every plan):

{swatch}
"""


def record_grasps(
    path: str | Path,
    name: str,
    points: np.ndarray | None,
    centres: np.ndarray,
    quats_wxyz: np.ndarray,
    widths: np.ndarray,
    scores: np.ndarray,
    pregrasp_centres: np.ndarray | None = None,
    cloud_note: str = "the object's point cloud",
    ks: Sequence[int] = TOP_K,
    application_id: str = "l2g-exp",
) -> Path:
    """Write one cloud's grasps to the .rrd `path`, everything static (no timeline).

    points (P, 3) or None (no `cloud` entity), centres (G, 3) m, quats_wxyz (G, 4), widths (G,)
    m, scores (G,) sorted in descending order, pregrasp_centres (G, 3) m or None; all in the
    table frame. Entities: `description` (Markdown, naming the cloud by `cloud_note`),
    `cloud`, `grasps/top_{k:03d}` for each k in `ks` (coloured by `score_colours`) and, with
    pre-grasps, `approach`. Written atomically; returns `path` as a Path.
    """
    ks = list(ks)
    if not ks or any(not 1 <= k <= 100 for k in ks):
        raise ValueError(f"ks must be percentages in [1, 100], got {ks}")
    scores = np.asarray(scores, dtype=np.float64)
    if scores.ndim != 1 or np.isnan(scores).any() or (np.diff(scores) > 0).any():
        raise ValueError("scores must be (G,) sorted in descending order")
    n = len(scores)
    lines = gripper_lines(centres, quats_wxyz, widths)  # checks the shapes
    if pregrasp_centres is not None and np.shape(pregrasp_centres) != (n, 3):
        raise ValueError(f"pregrasp_centres must have shape ({n}, 3)")
    colours = score_colours(scores)
    pairs = zip(scores.tolist(), np.asarray(widths).tolist(), strict=True)
    labels = [f"#{i + 1} score {s:.3f} width {1000 * w:.0f} mm" for i, (s, w) in enumerate(pairs)]
    path = Path(path)
    with _recording(path, application_id) as rec:
        rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True, strict=True)
        text = _plan_description(name, cloud_note, ks, pregrasp_centres is not None)
        document = rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN)
        rec.log("description", document, static=True, strict=True)
        if points is not None and len(points):
            cloud = rr.Points3D(np.asarray(points), radii=CLOUD_RADIUS, colors=CLOUD_COLOUR)
            rec.log("cloud", cloud, static=True, strict=True)
        for k in ks:
            count = top_count(n, k)
            if count == 0:
                continue
            strips = gripper_strips(lines, colours, labels, count)
            rec.log(f"grasps/top_{k:03d}", strips, static=True, strict=True)
        if pregrasp_centres is not None and n:
            count = top_count(n, APPROACH_TOP_K)
            start = np.asarray(pregrasp_centres, dtype=np.float64)[:count]
            arrows = rr.Arrows3D(
                origins=start,
                vectors=np.asarray(centres, dtype=np.float64)[:count] - start,
                radii=APPROACH_RADIUS,
                colors=colours[:count],
                labels=labels[:count],
                show_labels=False,
            )
            rec.log("approach", arrows, static=True, strict=True)
    return path


# ------------------------------------------------------------------ predict's JSON


def _plan_error(path: Path, problem: str) -> RecordingError:
    return RecordingError(
        f"{path}: not the .json of `l2g-exp predict` ({problem}); view a .rrd or a predict .json"
    )


def _matrices(path: Path, grasps: list, frame: str, key: str) -> np.ndarray | None:
    """(G, 4, 4) of grasps[i][frame][key]; None when the first grasp has no such key."""
    if grasps and key not in grasps[0].get(frame, {}):
        return None
    try:
        out = np.array([g[frame][key] for g in grasps], dtype=np.float64).reshape(-1, 4, 4)
    except (KeyError, TypeError, ValueError):
        raise _plan_error(path, f"grasps[*].{frame}.{key} must be 4 x 4 matrices") from None
    if not np.isfinite(out).all():
        raise _plan_error(path, f"grasps[*].{frame}.{key} must be finite")
    return out


def _plan_cloud(doc: dict, path: Path) -> tuple[np.ndarray | None, str]:
    """The cloud to show with a plan, in the table frame, and a note saying which it is.

    The cloud file the JSON names (as written, else beside the JSON by its name), brought into
    the table frame with the inverse of `table_to_camera` for a camera cloud; else the points
    the model saw, "cloud" of the .npz beside the JSON; else None."""
    source = doc.get("cloud")
    if isinstance(source, str) and source:
        for candidate in (Path(source), path.parent / Path(source).name):
            if candidate.is_file():
                try:
                    points = read_cloud(candidate)
                except CloudError:
                    break
                to_camera = doc.get("table_to_camera")
                if to_camera is not None:
                    points = transform_points(np.linalg.inv(np.asarray(to_camera)), points)
                    return points, f"{candidate}, moved from the camera into the table frame"
                return points, f"{candidate}"
    npz = path.with_suffix(".npz")
    if npz.is_file():
        try:
            with np.load(npz) as arrays:
                if "cloud" in arrays.files:
                    seen = arrays["cloud"]
                    return seen, f"the {len(seen)} points the model saw ({npz})"
        except (OSError, ValueError):
            pass
    return None, f"not shown: neither {source!r} nor {npz.name} holds it"


def record_plan_json(json_path: str | Path, rrd_path: str | Path) -> Path:
    """The recording (`record_grasps`) of a plan that `l2g-exp predict` wrote: its grasps'
    table-frame poses, widths and scores, pre-grasps when the file has them, and its cloud
    (`_plan_cloud`). Raises RecordingError, naming the file, for anything else."""
    path = Path(json_path)
    if not path.is_file():
        raise RecordingError(f"cannot view {path}: no such file")
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise _plan_error(path, f"unreadable JSON: {err}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("grasps"), list):
        raise _plan_error(path, "no 'grasps' list")
    grasps = doc["grasps"]
    try:
        scores = np.array([g["score"] for g in grasps], dtype=np.float64)
        widths = np.array([g["width"] for g in grasps], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        raise _plan_error(path, "each grasp needs a numeric 'score' and 'width'") from None
    poses = _matrices(path, grasps, "table", "pose")
    if poses is None:
        raise _plan_error(path, "grasps[*].table.pose is missing")
    pregrasp = _matrices(path, grasps, "table", "pregrasp_pose")
    order = np.argsort(-scores, kind="stable")
    points, note = _plan_cloud(doc, path)
    return record_grasps(
        rrd_path,
        Path(str(doc.get("cloud") or path.name)).name,
        points,
        poses[order, :3, 3],
        matrix_to_quat_wxyz(poses[order, :3, :3]),
        widths[order],
        scores[order],
        None if pregrasp is None else pregrasp[order, :3, 3],
        cloud_note=note,
    )


def recording_to_view(path: str | Path, folder: str | Path) -> Path:
    """The .rrd to show for `path`: itself for a .rrd, a recording built in `folder` for the
    .json of `l2g-exp predict`. Raises RecordingError for a missing file or another kind."""
    path = Path(path)
    if not path.exists():
        raise RecordingError(f"cannot view {path}: no such file")
    if not path.is_file():
        raise RecordingError(f"cannot view {path}: not a file")
    suffix = path.suffix.lower()
    if suffix == ".rrd":
        return path
    if suffix == ".json":
        return record_plan_json(path, Path(folder) / f"{path.stem}.rrd")
    raise RecordingError(
        f"cannot view {path}: neither a Rerun recording (.rrd) nor the .json of l2g-exp predict"
    )


def checked(rrd: Path, source: str | Path) -> Path:
    """`rrd` once `rerun rrd verify` passes it and it holds a recording (a file cut short by
    a full disk or a copy still under way fails: the viewer would show part of it without a
    word); RecordingError, one line naming `source`, otherwise."""
    try:
        verify_rrd(rrd)
    except RecordingError as err:
        lines = [line.strip() for line in str(err).splitlines() if line.strip()]
        reason = next((line for line in lines[1:] if not line.startswith("Error")), lines[-1])
        raise RecordingError(
            f"cannot view {source}: {Path(rrd).name} is not a whole Rerun recording "
            f"(rerun rrd verify: {reason.strip(chr(34))})"
        ) from None
    return rrd


def open_native(path: str | Path) -> Path:
    """Open a .rrd, or predict's .json (built into a recording in a new temporary folder, left
    for the viewer to read), in the native viewer (`l2g.tracking.recording.open_viewer`);
    returns the .rrd shown. A recording built for a viewer that could not start is removed."""
    path = Path(path)
    if path.suffix.lower() != ".json" or not path.is_file():
        rrd = recording_to_view(path, path.parent)  # a .rrd, else the reason it is refused
        open_viewer(checked(rrd, path))
        return rrd
    folder = Path(tempfile.mkdtemp(prefix="l2g-view-"))
    try:
        rrd = recording_to_view(path, folder)
        open_viewer(rrd, source=path)
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    return rrd


# ------------------------------------------------------------------ the web viewer


def viewer_url(web_port: int, grpc_port: int) -> str:
    """The address that opens the web viewer with the recording streamed from `grpc_port`."""
    source = f"rerun+http://{WEB_HOST}:{grpc_port}/proxy"
    return f"http://{WEB_HOST}:{web_port}/?url={quote(source, safe='')}"


def free_port() -> int:
    """A TCP port on WEB_HOST that nothing listens on now (the OS's pick)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((WEB_HOST, 0))
        return s.getsockname()[1]


def _port_taken(port: int) -> bool:
    """Whether something already listens on WEB_HOST:port (or on every interface)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server will
        try:
            s.bind((WEB_HOST, port))
        except OSError:
            return True
    return False


def check_port_numbers(web_port: int, grpc_port: int) -> None:
    """ValueError, naming the option, for a port out of range or one browsers refuse (the page
    and the recording's stream are both fetched by the browser)."""
    for option, port in (("--port", web_port), ("--grpc-port", grpc_port)):
        if not 0 <= port <= 65535:
            raise ValueError(f"{option} {port}: a port is a number in 1-65535 (0: any free one)")
        if port in BROWSER_BLOCKED_PORTS:
            raise ValueError(
                f"{option} {port}: browsers refuse that port (ERR_UNSAFE_PORT); choose another, "
                "or 0 for any free one"
            )


def check_ports(web_port: int, grpc_port: int) -> tuple[int, int]:
    """The two ports to serve on: 0 becomes a free port; ValueError for a port out of range,
    the same port twice or a port in use, naming the option to change."""
    check_port_numbers(web_port, grpc_port)
    if web_port and web_port == grpc_port:
        raise ValueError(f"--port and --grpc-port are both {web_port}; they need two ports")
    ports = []
    for option, port in (("--port", web_port), ("--grpc-port", grpc_port)):
        if port == 0:
            port = free_port()
            while port in ports:
                port = free_port()
        elif _port_taken(port):
            raise ValueError(
                f"{option} {port}: the port is in use on {WEB_HOST} (another viewer?); pass "
                f"another, e.g. {option} 0 for any free one"
            )
        ports.append(port)
    return ports[0], ports[1]


def rerun_binary() -> str:
    """The Rerun binary itself, not the `rerun` script beside the interpreter: that script
    runs the binary as its child, which a signal to the script would leave running."""
    override = os.environ.get("RERUN_CLI_PATH")  # as rerun_cli honours it
    if override:
        return override
    import rerun_cli

    binary = Path(rerun_cli.__file__).parent / ("rerun.exe" if os.name == "nt" else "rerun")
    if binary.is_file():
        return str(binary)
    from l2g.tracking.recording import _rerun_executable

    return _rerun_executable()


def _die_with_parent() -> None:
    """Linux: the server gets SIGTERM if this process dies, even of SIGKILL (prctl)."""
    import ctypes

    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def _answers(url: str) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=1.0) as response:
            return response.status == 200
    except (urllib.error.URLError, OSError):
        return False


def _listens(port: int) -> bool:
    try:
        with socket.create_connection((WEB_HOST, port), timeout=1.0):
            return True
    except OSError:
        return False


class _Stop(Exception):
    """SIGTERM arrived: stop serving."""


def _raise_stop(signum: int, frame: Any) -> None:
    raise _Stop


def _stop(proc: subprocess.Popen) -> None:
    """SIGTERM to the server's process group, then SIGKILL after STOP_TIMEOUT."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    try:
        proc.wait(STOP_TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def serve_web(
    path: str | Path,
    web_port: int = WEB_PORT,
    grpc_port: int = GRPC_PORT,
    on_ready: Callable[[str, int, int], None] = lambda url, web, grpc: print(url),
) -> None:
    """Serve Rerun's web viewer with a .rrd, or predict's .json (`recording_to_view`, built in a
    temporary folder removed at the end), on 127.0.0.1 until Ctrl-C or SIGTERM, once the
    recording is verified whole (`checked`).

    Runs `rerun RRD --serve-web --bind 127.0.0.1` on web_port (the page) and grpc_port (the
    recording), 0 for free ones (`check_ports`); calls on_ready(viewer_url(web_port,
    grpc_port), web_port, grpc_port) once both answer; on Ctrl-C (KeyboardInterrupt) or
    SIGTERM stops the server (`_stop`) and returns. Raises ValueError for unusable ports,
    RecordingError for a file it cannot show or, with Rerun's message, if the server does not
    start or stops by itself.
    The server dies with this process (Linux).
    """
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_stop) if main else None
    try:
        web_port, grpc_port = check_ports(web_port, grpc_port)
        with tempfile.TemporaryDirectory(prefix="l2g-view-") as folder:
            rrd = checked(recording_to_view(path, folder), path)
            _serve(rrd, web_port, grpc_port, on_ready)
    except (KeyboardInterrupt, _Stop):
        pass
    finally:
        if main:
            signal.signal(signal.SIGTERM, previous)


def _serve(
    rrd: Path, web_port: int, grpc_port: int, on_ready: Callable[[str, int, int], None]
) -> None:
    """Run the server of `serve_web` on a .rrd and two free ports; stop it on any exception
    (KeyboardInterrupt and _Stop included) or when it stopped by itself."""
    memory = max(MIN_SERVER_MEMORY_MIB, 4 * math.ceil(rrd.stat().st_size / 2**20))
    cmd = [
        rerun_binary(), str(rrd), "--serve-web", "--bind", WEB_HOST,
        "--port", str(grpc_port), "--web-viewer-port", str(web_port),
        "--server-memory-limit", f"{memory}MiB",
    ]  # fmt: skip
    with tempfile.TemporaryFile() as log:
        proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "NO_COLOR": "1"},
            start_new_session=True,
            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
        )
        try:
            deadline = time.monotonic() + START_TIMEOUT
            while not (_answers(f"http://{WEB_HOST}:{web_port}/") and _listens(grpc_port)):
                if proc.poll() is not None:
                    raise RecordingError(
                        f"the Rerun web viewer did not start (exit {proc.returncode}): "
                        f"{last_message(log)}"
                    )
                if time.monotonic() > deadline:
                    raise RecordingError(
                        f"the Rerun web viewer did not answer on {WEB_HOST}:{web_port} and "
                        f":{grpc_port} within {START_TIMEOUT:.0f} s: {last_message(log)}"
                    )
                time.sleep(0.1)
            on_ready(viewer_url(web_port, grpc_port), web_port, grpc_port)
            code = proc.wait()
            raise RecordingError(
                f"the Rerun web viewer stopped by itself (exit {code}): {last_message(log)}"
            )
        finally:
            _stop(proc)
