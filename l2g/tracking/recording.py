"""Rerun recordings, written headless.

Predictions of one model on one test set become one .rrd file (`record_predictions`), training
curves another (`record_scalars`); both are written without a viewer, through a dedicated
`rerun.RecordingStream` per file, to a temporary file that is renamed onto the final name only
once the stream has been flushed and closed. `verify_rrd` and `entity_paths` check a written
file; `open_viewer` starts the Rerun viewer on one where a display is available.

Grasps are (centre (3,), quaternion wxyz (4,), width) in metres, world frame, table at z = 0,
z up; the gripper frame's X is the closing direction and the palm sits on +Z (REFERENCE.md).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from collections import defaultdict
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from numbers import Integral, Real
from pathlib import Path
from typing import IO

import numpy as np
import rerun as rr
from rerun.chunk import RrdReader

from l2g.data.sim import OUTCOME_NAMES
from l2g.grasp import MAX_WIDTH, quat_wxyz_to_matrix, top_count
from l2g.io import atomic_path

MIN_WIDTH = 0.002  # m, narrowest opening drawn, so a closed gripper stays visible
FINGERTIP_Z = -0.009  # m, fingertips in the grasp frame (GPNet's Robotiq 2F-85 model)
FINGER_BASE_Z = 0.039  # m, finger bases (palm) in the grasp frame
STEM_LENGTH = 0.04  # m, the wireframe's stem above the palm, along +Z
STRIPS_PER_GRASP = 2  # gripper_lines draws each grasp as fingers + stem

TOP_K = (10, 30, 50, 100)
"""Default top-k% levels of `record_predictions`: the best k% of the grasps by score."""

OUTCOME_COLOURS = np.array(
    [
        [40, 180, 70],  # success: green
        [215, 25, 25],  # collision_ground: red
        [245, 130, 20],  # collision_object: orange
        [200, 40, 200],  # untouched: magenta
        [255, 105, 150],  # incorrect_contact: pink
        [130, 10, 40],  # fallen: dark red
        [250, 190, 0],  # timeout: amber
    ],
    dtype=np.uint8,
)
"""(7, 3) RGB uint8: OUTCOME_COLOURS[code] draws a grasp with simulator outcome `code`."""
OUTCOME_COLOURS.setflags(write=False)
NOT_SIMULATED = -1  # a sim_outcome code: this grasp was not simulated (drawn grey)
UNSIMULATED_COLOUR = np.array([150, 150, 150], dtype=np.uint8)
"""(3,) RGB uint8 of grasps without a simulated outcome: grey."""
UNSIMULATED_COLOUR.setflags(write=False)
CLOUD_COLOUR = np.array([110, 140, 185], dtype=np.uint8)  # neutral slate blue
CLOUD_RADIUS = 0.001  # m, point radius of the object cloud
LINE_RADIUS = 0.0004  # m, line radius of the gripper wireframes


class RecordingError(RuntimeError):
    """A recording cannot be written, verified, read or shown."""


def gripper_lines(
    centres: np.ndarray, quats_wxyz: np.ndarray, widths: np.ndarray
) -> list[np.ndarray]:
    """Gripper wireframes in world coordinates, two line strips per grasp.

    centres (G, 3) m, quats_wxyz (G, 4), widths (G,) m, clipped to [MIN_WIDTH, MAX_WIDTH].
    Returns 2G strips (STRIPS_PER_GRASP = 2), grasp i at 2i and 2i + 1:

    - 2i, the fingers, (4, 3): left fingertip (-w/2, 0, FINGERTIP_Z) -> left finger base
      (-w/2, 0, FINGER_BASE_Z) -> right finger base (+w/2, 0, FINGER_BASE_Z) -> right
      fingertip (+w/2, 0, FINGERTIP_Z);
    - 2i + 1, the stem, (2, 3): (0, 0, FINGER_BASE_Z) -> (0, 0, FINGER_BASE_Z + STEM_LENGTH).

    These are grasp-frame points, as NVlabs/acronym's create_gripper_marker; one polyline could
    draw the T-shape only by going over the stem twice.
    """
    centres = np.asarray(centres, dtype=np.float64)
    quats = np.asarray(quats_wxyz, dtype=np.float64)
    widths = np.asarray(widths, dtype=np.float64)
    if centres.ndim != 2 or centres.shape[1] != 3:
        raise ValueError(f"centres must have shape (G, 3), got {centres.shape}")
    n = len(centres)
    if quats.shape != (n, 4):
        raise ValueError(f"quats_wxyz must have shape ({n}, 4), got {quats.shape}")
    if widths.shape != (n,):
        raise ValueError(f"widths must have shape ({n},), got {widths.shape}")
    for name, array in (("centres", centres), ("quats_wxyz", quats), ("widths", widths)):
        if not np.isfinite(array).all():
            raise ValueError(f"{name} must be finite")
    if (np.linalg.norm(quats, axis=-1) == 0).any():
        raise ValueError("quats_wxyz must be non-zero")
    half = 0.5 * np.clip(widths, MIN_WIDTH, MAX_WIDTH)
    zero = np.zeros_like(half)
    x = np.stack([-half, -half, half, half, zero, zero], axis=1)  # (G, 6)
    z = np.array([FINGERTIP_Z, FINGER_BASE_Z, FINGER_BASE_Z, FINGERTIP_Z, FINGER_BASE_Z,
                  FINGER_BASE_Z + STEM_LENGTH])  # fmt: skip
    local = np.stack([x, np.zeros_like(x), np.broadcast_to(z, x.shape)], axis=-1)  # (G, 6, 3)
    world = centres[:, None, :] + np.einsum("gij,gkj->gki", quat_wxyz_to_matrix(quats), local)
    return [
        strip
        for fingers, stem in zip(world[:, :4], world[:, 4:], strict=True)
        for strip in (fingers, stem)
    ]


def _description(ks: Sequence[int]) -> str:
    """The static Markdown text that explains a predictions recording."""
    swatch = "\n".join(
        f"- `#{r:02x}{g:02x}{b:02x}` {name}"
        for (r, g, b), name in zip(OUTCOME_COLOURS.tolist(), OUTCOME_NAMES, strict=True)
    )
    r, g, b = UNSIMULATED_COLOUR.tolist()
    levels = ", ".join(f"`grasps/top_{k:03d}`" for k in ks)
    return f"""# Grasp predictions

One step of the `view` timeline per test view; `view_name` names it.

- `cloud`: the view's object point cloud (metres, world frame, table at z = 0, z up).
- {levels}: the best k% of the view's predicted grasps by score (at least one), as gripper
  wireframes: fingers from the fingertips to the palm, and a stem above the palm (the gripper
  approaches along the stem, towards the fingertips). Each level contains the ones before it:
  toggle the levels with their eye icons in the blueprint panel. Hover a grasp for its rank,
  score and outcome.

Colours, by simulated outcome:

{swatch}
- `#{r:02x}{g:02x}{b:02x}` not simulated
"""


def _view_arrays(view: Mapping, index: int) -> dict[str, np.ndarray]:
    """Check one view mapping of `record_predictions`; return its arrays as numpy."""
    name = view.get("name")
    if not isinstance(name, str) or not name:
        raise ValueError(f"view {index}: 'name' must be a non-empty str, got {name!r}")
    missing = {"points", "centres", "quaternions_wxyz", "widths", "scores"} - set(view)
    if missing:
        raise ValueError(f"view {name!r}: missing {sorted(missing)}")
    points = np.asarray(view["points"], dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or not np.isfinite(points).all():
        raise ValueError(f"view {name!r}: points must be finite (P, 3), got {points.shape}")
    scores = np.asarray(view["scores"], dtype=np.float64)
    if scores.ndim != 1:
        raise ValueError(f"view {name!r}: scores must have shape (G,), got {scores.shape}")
    n = len(scores)
    grasps = {
        key: np.asarray(view[key], dtype=np.float64)
        for key in ("centres", "quaternions_wxyz", "widths")
    }
    for key, shape in (("centres", (n, 3)), ("quaternions_wxyz", (n, 4)), ("widths", (n,))):
        if grasps[key].shape != shape:
            raise ValueError(
                f"view {name!r}: {key} must have shape {shape}, got {grasps[key].shape}"
            )
    if (np.diff(scores) > 0).any() or np.isnan(scores).any():
        raise ValueError(f"view {name!r}: scores must be sorted in descending order")
    outcome = view.get("sim_outcome")
    if outcome is not None:
        outcome = np.asarray(outcome)
        if outcome.shape != scores.shape or not np.issubdtype(outcome.dtype, np.integer):
            raise ValueError(
                f"view {name!r}: sim_outcome must be {scores.shape} integer codes or None, "
                f"got {outcome.dtype} {outcome.shape}"
            )
        if ((outcome < NOT_SIMULATED) | (outcome >= len(OUTCOME_NAMES))).any():
            raise ValueError(
                f"view {name!r}: sim_outcome codes must be in [{NOT_SIMULATED}, "
                f"{len(OUTCOME_NAMES) - 1}] ({NOT_SIMULATED}: not simulated)"
            )
    return {"points": points, **grasps, "scores": scores, "sim_outcome": outcome}


@contextmanager
def _recording(path: str | Path, application_id: str) -> Iterator[rr.RecordingStream]:
    """A new recording stream saving to a temporary file beside `path`.

    The file is renamed onto `path` after the block, once the stream is flushed and closed;
    if the block raises, the temporary file is removed and `path` is left as it was.
    """
    with atomic_path(path) as tmp:
        rec = rr.RecordingStream(application_id)
        if not rec.is_enabled():
            raise RecordingError(f"cannot write {path}: Rerun logging is off (RERUN env var)")
        rec.set_log_time_enabled(False)  # the data's own timeline is the only one
        rec.save(tmp)
        try:
            yield rec
            rec.flush()
        finally:
            rec.disconnect()


def record_predictions(
    path: str | Path,
    views: Sequence[Mapping],
    ks: Sequence[int] = TOP_K,
    application_id: str = "l2g-exp",
) -> Path:
    """Write the predictions of one model on one test set, every view, to the .rrd `path`.

    Each view maps "name" (str, e.g. "bottle_003/view_2"), "points" (P, 3) m, "centres"
    (G, 3) m, "quaternions_wxyz" (G, 4), "widths" (G,) m, "scores" (G,) sorted in descending
    order, and optionally "sim_outcome" (G,) simulator outcome codes (NOT_SIMULATED for a
    grasp left out of a subsampled simulation) or None.

    Layout: view i at step i of the sequence timeline "view", holding `view_name` (a
    TextDocument), `cloud` (Points3D) and, for each k in `ks`, `grasps/top_{k:03d}`: the best
    top_count(G, k) grasps as gripper_lines coloured by OUTCOME_COLOURS (UNSIMULATED_COLOUR
    without sim_outcome). A view without points or grasps clears those entities. A static
    `description` TextDocument explains the layout and colours; the world is right-handed,
    z up. Parent folders are created. Returns `path` as a Path.
    """
    ks = list(ks)
    if not ks or any(not isinstance(k, Integral) or not 1 <= k <= 100 for k in ks):
        raise ValueError(f"ks must be integer percentages in [1, 100], got {ks}")
    if len(set(ks)) != len(ks):
        raise ValueError(f"ks must not repeat, got {ks}")
    if not views:
        raise ValueError("views is empty: a recording needs at least one view")
    arrays = [_view_arrays(view, i) for i, view in enumerate(views)]
    path = Path(path)
    with _recording(path, application_id) as rec:
        rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True, strict=True)
        rec.log(
            "description",
            rr.TextDocument(_description(ks), media_type=rr.MediaType.MARKDOWN),
            static=True,
            strict=True,
        )
        for i, (view, a) in enumerate(zip(views, arrays, strict=True)):
            rec.set_time("view", sequence=i)
            rec.log("view_name", rr.TextDocument(view["name"]), strict=True)
            if len(a["points"]):
                cloud = rr.Points3D(a["points"], radii=CLOUD_RADIUS, colors=CLOUD_COLOUR)
                rec.log("cloud", cloud, strict=True)
            else:
                rec.log("cloud", rr.Clear(recursive=False), strict=True)
            _log_grasps(rec, a, ks)
    return path


def _log_grasps(rec: rr.RecordingStream, a: Mapping[str, np.ndarray], ks: Sequence[int]) -> None:
    """Log one view's `grasps/top_{k:03d}` entities (cleared when the view has no grasps)."""
    n = len(a["scores"])
    counts = {k: top_count(n, k) for k in ks}
    shown = max(counts.values())
    lines = gripper_lines(a["centres"][:shown], a["quaternions_wxyz"][:shown], a["widths"][:shown])
    outcome = a["sim_outcome"]
    if outcome is None:
        colours = np.broadcast_to(UNSIMULATED_COLOUR, (shown, 3))
        outcomes = ["not simulated"] * shown
    else:
        top = outcome[:shown]
        colours = np.where(
            (top >= 0)[:, None], OUTCOME_COLOURS[np.maximum(top, 0)], UNSIMULATED_COLOUR
        )
        outcomes = [OUTCOME_NAMES[c] if c >= 0 else "not simulated" for c in top.tolist()]
    labels = [
        f"#{rank + 1} score {score:.3f} {name}"
        for rank, (score, name) in enumerate(
            zip(a["scores"][:shown].tolist(), outcomes, strict=True)
        )
    ]
    for k, count in counts.items():
        entity = f"grasps/top_{k:03d}"
        if count == 0:
            rec.log(entity, rr.Clear(recursive=False), strict=True)
            continue
        rec.log(entity, gripper_strips(lines, colours, labels, count), strict=True)


def gripper_strips(
    lines: np.ndarray, colours: np.ndarray, labels: Sequence[str], count: int
) -> rr.LineStrips3D:
    """The first `count` grasps' gripper wireframes (`gripper_lines`, STRIPS_PER_GRASP strips
    a grasp), each grasp in its colour (count, 3) and with its hover label."""
    return rr.LineStrips3D(
        lines[: STRIPS_PER_GRASP * count],
        radii=LINE_RADIUS,
        colors=np.repeat(np.asarray(colours)[:count], STRIPS_PER_GRASP, axis=0),
        labels=np.repeat(list(labels)[:count], STRIPS_PER_GRASP).tolist(),
        show_labels=False,
    )


def record_scalars(
    path: str | Path,
    rows: Sequence[Mapping[str, float]],
    step_key: str = "step",
    prefix: str = "train",
    application_id: str = "l2g-exp",
) -> Path:
    """Write training curves to the .rrd `path`.

    Each row maps `step_key` to an integer step and any number of names to float values; each
    value becomes a scalar of entity `{prefix}/{name}` at that step of the sequence timeline
    "step". Rows need not share names. A "/" in `prefix` or a name nests entities; other
    characters that entity paths reserve are escaped (entity_paths returns "my\\ loss" for
    "my loss"). Parent folders are created. Returns `path` as a Path.
    """
    series: dict[str, tuple[list[int], list[float]]] = defaultdict(lambda: ([], []))
    for i, row in enumerate(rows):
        step = row.get(step_key)
        if isinstance(step, bool) or not (
            isinstance(step, Integral) or (isinstance(step, Real) and float(step).is_integer())
        ):
            raise ValueError(f"row {i}: {step_key!r} must be an integer step, got {step!r}")
        for name, value in row.items():
            if name == step_key:
                continue
            if isinstance(value, bool) or not isinstance(value, Real):
                raise ValueError(f"row {i}: {name!r} must be a float, got {value!r}")
            steps, values = series[name]
            steps.append(int(step))
            values.append(float(value))
    path = Path(path)
    with _recording(path, application_id) as rec:
        for name, (steps, values) in series.items():
            rec.send_columns(
                rr.new_entity_path([*prefix.split("/"), *name.split("/")]),
                indexes=[rr.TimeColumn("step", sequence=steps)],
                columns=rr.Scalars.columns(scalars=values),
                strict=True,
            )
    return path


def _rerun_executable() -> str:
    """The `rerun` CLI beside this interpreter, else the one on PATH."""
    beside = Path(sys.executable).parent / "rerun"
    if beside.is_file():
        return str(beside)
    found = shutil.which("rerun")
    if found is None:
        raise RecordingError(
            f"no `rerun` executable beside {sys.executable} or on PATH (pip install rerun-sdk)"
        )
    return found


def verify_rrd(path: str | Path) -> None:
    """Check that `rerun rrd verify` loads the .rrd `path` and that it holds a recording.

    `rerun rrd verify` passes an empty or header-only file ("0 files verified"), hence the
    second check. Raises RecordingError, with the tool's output, if either fails.
    """
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"cannot verify {path}: no such file")
    proc = subprocess.run(
        [_rerun_executable(), "rrd", "verify", str(path)],
        capture_output=True,
        text=True,
        env={**os.environ, "NO_COLOR": "1"},
    )
    if proc.returncode != 0:
        raise RecordingError(
            f"rerun rrd verify failed on {path.name} (exit {proc.returncode}):\n"
            f"{proc.stdout}{proc.stderr}".rstrip()
        )
    if not _reader(path).recordings():
        raise RecordingError(f"{path.name} holds no recording")


def _reader(path: Path) -> RrdReader:
    """An RrdReader on `path`; RecordingError if the file is missing or not an .rrd."""
    if not path.is_file():
        raise RecordingError(f"cannot read {path}: no such file")
    try:
        return RrdReader(path)
    except RuntimeError as error:
        raise RecordingError(f"cannot read {path.name}: {error}") from error


def entity_paths(path: str | Path) -> set[str]:
    """The entity paths of the first recording in the .rrd `path`, without a leading '/'.

    The root entity comes back as "/"; Rerun's own property entities are left out. Only the
    file's footer (manifest), which RecordingStream.save writes by default, is read; a file
    without one raises RecordingError.
    """
    path = Path(path)
    reader = _reader(path)
    try:
        schema = reader.store().schema()
    except (RuntimeError, ValueError) as error:
        raise RecordingError(f"cannot read the entities of {path.name}: {error}") from error
    return {entity.lstrip("/") or "/" for entity in schema.entity_paths()}


def last_message(log: IO[bytes]) -> str:
    """The most telling line of a Rerun process's output, read from the file `log`: its last
    'Error' line, else its last non-empty line."""
    log.seek(0)
    lines = [line.strip() for line in log.read().decode(errors="replace").splitlines()]
    lines = [line for line in lines if line]
    errors = [line for line in lines if line.startswith("Error") or " ERROR " in line]
    return (errors or lines or ["(no output)"])[-1]


VIEWER_START_CHECK = 2.0  # s: a native viewer that cannot open a window exits within this


def _elsewhere(source: Path) -> str:
    """How else to look at `source` (a .rrd, or what a recording was built from)."""
    there = (
        f"`rerun {source.name}` there (install the viewer there with "
        f"`pip install rerun-sdk=={rr.__version__}`)"
        if source.suffix.lower() == ".rrd"
        else f"`l2g-exp view {source.name}` there"
    )
    return (
        f"Run `l2g-exp view {source} --web` to serve the web viewer on 127.0.0.1 and open its "
        f"address in a browser, or copy {source.name} to a machine with a display and run "
        f"{there}."
    )


def check_display(source: str | Path) -> None:
    """RecordingError, on Linux, if neither DISPLAY nor WAYLAND_DISPLAY is set: no native
    viewer can open a window. The message names `source`, the file the user asked to see."""
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise RecordingError(
            f"cannot view {source}: no display available (neither DISPLAY nor WAYLAND_DISPLAY "
            f"is set). {_elsewhere(Path(source))}"
        )


def open_viewer(path: str | Path, source: str | Path | None = None) -> None:
    """Start the native Rerun viewer on the .rrd `path` and return without waiting for it.

    source: the file the user asked to see, named in the messages (default: `path`; another
    for a recording built from it). The viewer's own gRPC server (Rerun's default: every
    interface) is bound to 127.0.0.1. Raises RecordingError if the file is missing or not an
    .rrd, without a display (`check_display`), or if the viewer exits with an error within
    VIEWER_START_CHECK seconds (no window could be opened); the messages point to
    `l2g-exp view FILE --web`, the web viewer, and to viewing the file elsewhere.
    """
    path = Path(path)
    source = Path(source or path)
    if not path.is_file():
        raise RecordingError(f"cannot view {path}: no such file")
    if path.suffix.lower() != ".rrd":
        raise RecordingError(f"cannot view {path}: not a Rerun recording (.rrd)")
    check_display(source)
    with tempfile.TemporaryFile() as log:
        proc = subprocess.Popen(
            [_rerun_executable(), str(path), "--bind", "127.0.0.1"],
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "NO_COLOR": "1"},
            start_new_session=True,
        )
        try:
            code = proc.wait(VIEWER_START_CHECK)
        except subprocess.TimeoutExpired:
            return  # running: a window is open
        if code != 0:
            raise RecordingError(
                f"cannot view {source}: the Rerun viewer exited at start (exit {code}): "
                f"{last_message(log)}. {_elsewhere(source)}"
            )
