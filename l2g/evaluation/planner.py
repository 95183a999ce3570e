"""L2G as a grasp planner for a user's own point cloud (`l2g-exp predict`).

A cloud in the table frame (metres, table at z = 0, z up, the object near x, y = 0, as the
training data) goes straight to the model; a cloud in a camera frame is first brought into a
table frame found by RANSAC (`l2g.data.cloud_io.table_frame_from_camera`), and the grasps are
returned in both frames. Each grasp is written with its pose as a 4 x 4 matrix of the gripper
frame (X closing, Z toward the palm: the gripper approaches along -Z), as position and
quaternion in both orders (w, x, y, z as this project, x, y, z, w as ROS and pybullet), in both
finger orders (the second is the first turned half a turn about Z, the same physical grasp),
the pose of the simulator's hand frame (15 mm back along Z), a pre-grasp pose (a stated
distance back along Z, the approach's start), its two contacts, width and score.

The model's grasps are all kept by its `Predictor` (score_min 0) and cut at the user's
threshold here, so that a plan without a grasp can say what the best score was.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from l2g.data.cloud_io import check_surface, read_cloud, table_frame_from_camera
from l2g.device import resolve_device
from l2g.evaluation.evaluate import Prediction, Predictor
from l2g.grasp import (
    SIM_OFFSET,
    finger_swap,
    matrix_to_quat_wxyz,
    quat_wxyz_to_matrix,
    quat_wxyz_to_xyzw,
)
from l2g.io import atomic_path
from l2g.training.checkpoints import CheckpointError, model_from_checkpoint

MIN_POINTS = 32  # fewer points than this cannot describe an object
PREGRASP_DISTANCE = 0.10  # m back along the gripper's +Z: clear of a ~10 cm object's top
SCORE_MIN = 0.5  # the evaluation's threshold (REFERENCE.md)
DEVICES = "auto, cpu, cuda or cuda:N"


def check_device(spec: str) -> torch.device:
    """The torch device of --device: "auto" (CUDA when present, else the CPU), "cpu", "cuda"
    or "cuda:N". ValueError, naming the choices, for anything else or a GPU not present."""
    if spec != "auto":
        try:
            device = torch.device(spec)
        except RuntimeError:
            raise ValueError(f"--device {spec}: unknown device; use {DEVICES}") from None
        if device.type not in ("cpu", "cuda"):
            raise ValueError(f"--device {spec}: unknown device; use {DEVICES}")
        if device.type == "cuda":
            count = torch.cuda.device_count() if torch.cuda.is_available() else 0
            if count == 0:
                raise ValueError(f"--device {spec}: no CUDA device here; use --device cpu")
            if device.index is not None and device.index >= count:
                raise ValueError(
                    f"--device {spec}: only {count} CUDA device(s) here (cuda:0 to "
                    f"cuda:{count - 1})"
                )
    return resolve_device(spec)


def check_settings(
    score_min: float = SCORE_MIN, pregrasp_distance: float = PREGRASP_DISTANCE, seed: int = 0
) -> None:
    """ValueError, naming the option, for a score threshold outside [0, 1], a negative or
    infinite pre-grasp distance or a negative seed."""
    if not 0.0 <= score_min <= 1.0:
        raise ValueError(f"--score-min {score_min}: scores are in [0, 1]")
    if not 0.0 <= pregrasp_distance < float("inf"):
        raise ValueError(f"--pregrasp-distance {pregrasp_distance}: metres, >= 0")
    if seed < 0:
        raise ValueError(f"--seed {seed}: a seed is a number >= 0")


def check_output(path: Path, option: str) -> None:
    """ValueError, naming `option`, if `path` cannot be written as a file: a folder stands in
    its place, or one of its parents is a file."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{option} {path}: a folder stands there; give a file name")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{option} {path}: {parent} is a file, not a folder")
            return


def output_prefix(cloud: Path, out: Path | None) -> Path:
    """The prefix of predict's .npz and .json: <cloud>.grasps beside the cloud by default,
    inside `out` when it is a folder, else `out` (less a .npz or .json suffix). ValueError
    (`check_output`) when those files cannot be written."""
    cloud = Path(cloud)
    default = f"{cloud.stem}.grasps"
    if out is None:
        prefix = cloud.with_name(default)
    elif Path(out).is_dir():
        prefix = Path(out) / default
    else:
        prefix = Path(out)
        if prefix.suffix.lower() in (".npz", ".json"):
            prefix = prefix.with_suffix("")
    for suffix in (".npz", ".json"):
        check_output(Path(f"{prefix}{suffix}"), "--out")
    return prefix


def resolve_model(spec: str, data_root: Path = Path("data")) -> Path:
    """A checkpoint path from --model: a file, a run folder, or a run name under
    data/runs/ (e.g. l2g-0)."""
    path = Path(spec)
    for candidate in (
        path,
        path / "checkpoint.pt",
        Path(data_root) / "runs" / spec / "checkpoint.pt",
    ):
        if candidate.is_file():
            return candidate
    raise CheckpointError(
        f"{spec}: no checkpoint found (tried {path}, {path / 'checkpoint.pt'} and "
        f"{Path(data_root) / 'runs' / spec / 'checkpoint.pt'}); train one with `dvc repro` "
        "or pass the path of a checkpoint.pt"
    )


def load_predictor(spec: str, device: str = "auto", data_root: Path = Path("data")) -> Predictor:
    """The predictor of a trained model (see `resolve_model`), keeping every grasp whatever
    its score (`plan` applies the threshold); device as `check_device`."""
    dev = check_device(device)
    path = resolve_model(spec, data_root)
    net, model_cfg, _ = model_from_checkpoint(path, None, dev)  # non-finite weights refused
    return Predictor(net, model_cfg, score_min=0.0, device=dev)


@dataclass
class Plan:
    """Grasps for one cloud: `prediction` in the table frame, those scoring at least
    `score_min`; `best_score` the highest score of all the model's grasps within the
    gripper's opening and above the table (None when there was none), `proposed` their
    number; `to_input` (4, 4) maps table frame -> the input cloud's frame (identity for a
    table-frame cloud)."""

    prediction: Prediction
    to_input: np.ndarray
    source: str
    camera_frame: bool
    score_min: float = SCORE_MIN
    best_score: float | None = None
    proposed: int = 0


def _best(p: Prediction, n: int) -> Prediction:
    """The first n grasps of a score-sorted prediction."""
    return dataclasses.replace(p, **{key: value[:n] for key, value in p.arrays().items()})


def plan(
    predictor: Predictor,
    cloud_path: Path,
    camera_frame: bool = False,
    seed: int = 0,
    score_min: float = SCORE_MIN,
) -> Plan:
    """Read a cloud file (.ply, .pcd, .npy, .xyz) and predict its grasps scoring at least
    score_min, in [0, 1]."""
    check_settings(score_min=score_min, seed=seed)
    points = read_cloud(cloud_path, min_points=MIN_POINTS)
    check_surface(points, str(cloud_path), MIN_POINTS)
    to_input = np.eye(4)
    if camera_frame:
        points, cam_to_table = table_frame_from_camera(points, seed=seed, source=str(cloud_path))
        to_input = np.linalg.inv(cam_to_table)
    try:
        prediction = predictor(points, np.random.default_rng(seed))
    except ValueError as err:
        raise ValueError(
            f"{cloud_path}: {err} (the cloud must be in metres in the table frame, the object "
            "within 0.11 m of x, y = 0 and under 0.22 m; use --camera-frame for a camera cloud)"
        ) from None
    scores = prediction.scores
    best = float(scores[0]) if len(scores) else None
    kept = _best(prediction, int(np.count_nonzero(scores >= score_min)))
    source = str(Path(cloud_path).resolve())
    return Plan(kept, to_input, source, camera_frame, score_min, best, len(scores))


def no_grasp_message(result: Plan) -> str | None:
    """What to tell a user whose plan has no grasp; None when it has some."""
    if len(result.prediction.scores):
        return None
    if result.best_score is None:
        return (
            "no grasp: the model proposed none within the gripper's 85 mm opening above the "
            "table (GPNet also applies its own score threshold, 0.5, inside its inference); "
            "check that the cloud is in metres and in the table frame, or pass --camera-frame"
        )
    lower = np.floor(100 * result.best_score) / 100
    hint = f"--score-min {lower:.2f}" if lower > 0 else f"--score-min {result.best_score:.3g}"
    return (
        f"no grasp scored at least {result.score_min:g} (--score-min): the best of the "
        f"{result.proposed} proposed scored {result.best_score:.3f}; to keep more, lower the "
        f"threshold, e.g. {hint}"
    )


def grasp_poses(centres: np.ndarray, quats_wxyz: np.ndarray) -> np.ndarray:
    """(G, 3), (G, 4) -> (G, 4, 4) homogeneous gripper-frame poses."""
    poses = np.tile(np.eye(4), (len(centres), 1, 1))
    poses[:, :3, :3] = quat_wxyz_to_matrix(quats_wxyz)
    poses[:, :3, 3] = centres
    return poses


def _frame_grasps(
    p: Prediction, transform: np.ndarray, pregrasp_distance: float
) -> dict[str, np.ndarray]:
    """The grasps of p brought into a frame by transform (4, 4) from the table frame."""
    pose = transform[None] @ grasp_poses(p.centres, p.quaternions_wxyz)
    swapped = transform[None] @ grasp_poses(p.centres, finger_swap(p.quaternions_wxyz))
    hand, pregrasp = pose.copy(), pose.copy()
    hand[:, :3, 3] += SIM_OFFSET * pose[:, :3, 2]
    pregrasp[:, :3, 3] += pregrasp_distance * pose[:, :3, 2]
    identity = np.array_equal(transform, np.eye(4))  # the table frame: the model's own
    quats = p.quaternions_wxyz if identity else matrix_to_quat_wxyz(pose[:, :3, :3])
    return {
        "pose": pose,
        "pose_fingers_swapped": swapped,
        "hand_pose": hand,
        "pregrasp_pose": pregrasp,
        "centres": pose[:, :3, 3],
        "quaternions_wxyz": quats,
        "quaternions_xyzw": quat_wxyz_to_xyzw(quats),
        "contacts": p.contacts @ transform[:3, :3].T + transform[:3, 3],
    }


def plan_outputs(result: Plan, pregrasp_distance: float = PREGRASP_DISTANCE) -> dict[str, Any]:
    """The arrays of the .npz: table-frame grasps (DESIGN.md's prediction arrays, with
    quaternions_xyzw beside quaternions_wxyz), `{frame}_*` poses in the table and, for a
    camera cloud, the camera frame, the points the model saw (`cloud`, table frame) and
    `pregrasp_distance` (m)."""
    p = result.prediction
    table = _frame_grasps(p, np.eye(4), pregrasp_distance)
    out = {
        **p.arrays(),
        "quaternions_xyzw": quat_wxyz_to_xyzw(p.quaternions_wxyz),
        **{f"table_{k}": v for k, v in table.items()},
        "cloud": p.cloud,
        "pregrasp_distance": np.float64(pregrasp_distance),
    }
    if result.camera_frame:
        cam = _frame_grasps(p, result.to_input, pregrasp_distance)
        out.update({f"camera_{k}": v for k, v in cam.items()})
        out["table_to_camera"] = result.to_input
    return out


_FRAME_KEYS = {  # JSON key per grasp and frame: .npz array {frame}_<array>
    "centre": "centres",
    "quaternion_wxyz": "quaternions_wxyz",
    "quaternion_xyzw": "quaternions_xyzw",
    "pose": "pose",
    "pregrasp_pose": "pregrasp_pose",
    "pose_fingers_swapped": "pose_fingers_swapped",
    "hand_pose": "hand_pose",
    "contacts": "contacts",
}

CONVENTIONS = (
    "metres; each frame's grasps are in that frame (table: z up, table at z = 0; camera: the "
    "input cloud's own frame). pose: 4x4 of the gripper frame at the contacts' midpoint (the "
    "TCP, between the finger pads), X the closing axis, Z toward the palm: the gripper "
    "approaches along -Z. centre and quaternion_wxyz / quaternion_xyzw (ROS, MoveIt, "
    "pybullet): the same pose as position and orientation. pregrasp_pose: the same "
    "orientation, pregrasp_distance back along +Z, where the straight approach starts. "
    "pose_fingers_swapped: the same grasp with the fingers' order swapped (half a turn about "
    "Z); hand_pose: the gripper base frame 15 mm back along Z, as the simulator places it"
)


def write_plan(
    result: Plan, out_prefix: Path, pregrasp_distance: float = PREGRASP_DISTANCE
) -> tuple[Path, Path]:
    """<prefix>.npz and <prefix>.json, written atomically (both renamed into place once both
    are written; a failure leaves the previous pair); returns both paths."""
    check_settings(pregrasp_distance=pregrasp_distance)
    arrays = plan_outputs(result, pregrasp_distance)
    npz, js = Path(f"{out_prefix}.npz"), Path(f"{out_prefix}.json")
    frames = ["table"] + (["camera"] if result.camera_frame else [])
    grasps = []
    for i in range(len(result.prediction.scores)):
        g: dict[str, Any] = {
            "rank": i + 1,
            "score": float(arrays["scores"][i]),
            "width": float(arrays["widths"][i]),
        }
        for f in frames:
            g[f] = {key: arrays[f"{f}_{a}"][i].round(6).tolist() for key, a in _FRAME_KEYS.items()}
        grasps.append(g)
    doc = {
        "cloud": result.source,
        "frames": frames,
        "conventions": CONVENTIONS,
        "approach_axis": "-Z",
        "pregrasp_distance": pregrasp_distance,
        "score_min": result.score_min,
        "best_score": result.best_score,
        "proposed": result.proposed,
        "inference_ms": round(1000 * result.prediction.seconds, 2),
        "table_to_camera": result.to_input.round(6).tolist() if result.camera_frame else None,
        "grasps": grasps,
    }
    text = json.dumps(doc, indent=1) + "\n"
    with atomic_path(npz) as npz_tmp, atomic_path(js) as js_tmp:  # neither, or both
        np.savez_compressed(npz_tmp, **arrays)
        js_tmp.write_text(text)
    return npz, js
