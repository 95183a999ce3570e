"""L2G as a grasp planner for a user's own point cloud (`l2g-exp predict`).

A cloud in the table frame (metres, table at z = 0, z up, the object near x, y = 0, as the
training data) goes straight to the model; a cloud in a camera frame is first brought into a
table frame found by RANSAC (`l2g.cloud_io.table_frame_from_camera`), and the grasps are
returned in both frames. Each grasp is written with its pose as a 4 x 4 matrix of the gripper
frame (X closing, Z toward the palm: the gripper approaches along -Z), in both finger orders
(the second is the first turned half a turn about Z, the same physical grasp), the pose of the
simulator's hand frame (15 mm back along Z), its two contacts, width and score.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from l2g.cloud_io import read_cloud, table_frame_from_camera
from l2g.evaluate import Prediction, Predictor
from l2g.grasp import SIM_OFFSET, finger_swap, quat_wxyz_to_matrix
from l2g.io import write_npz, write_text
from l2g.train import CheckpointError, model_from_checkpoint, resolve_device

MIN_POINTS = 32  # fewer points than this cannot describe an object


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


def load_predictor(
    spec: str, device: str = "auto", score_min: float = 0.5, data_root: Path = Path("data")
) -> Predictor:
    """The predictor of a trained model (see `resolve_model`)."""
    dev = resolve_device(device)
    net, model_cfg, _ = model_from_checkpoint(resolve_model(spec, data_root), None, dev)
    return Predictor(net, model_cfg, score_min=score_min, device=dev)


@dataclass
class Plan:
    """Grasps for one cloud: `prediction` in the table frame; `to_input` (4, 4) maps table
    frame -> the input cloud's frame (identity for a table-frame cloud)."""

    prediction: Prediction
    to_input: np.ndarray
    source: str
    camera_frame: bool


def plan(predictor: Predictor, cloud_path: Path, camera_frame: bool = False, seed: int = 0) -> Plan:
    """Read a cloud file (.ply, .pcd, .npy, .xyz) and predict its grasps."""
    points = read_cloud(cloud_path, min_points=MIN_POINTS)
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
    return Plan(prediction, to_input, str(cloud_path), camera_frame)


def grasp_poses(centres: np.ndarray, quats_wxyz: np.ndarray) -> np.ndarray:
    """(G, 3), (G, 4) -> (G, 4, 4) homogeneous gripper-frame poses."""
    poses = np.tile(np.eye(4), (len(centres), 1, 1))
    poses[:, :3, :3] = quat_wxyz_to_matrix(quats_wxyz)
    poses[:, :3, 3] = centres
    return poses


def _frame_grasps(p: Prediction, transform: np.ndarray) -> dict[str, np.ndarray]:
    pose = transform[None] @ grasp_poses(p.centres, p.quaternions_wxyz)
    swapped = transform[None] @ grasp_poses(p.centres, finger_swap(p.quaternions_wxyz))
    hand = pose.copy()
    hand[:, :3, 3] += SIM_OFFSET * pose[:, :3, 2]
    contacts = p.contacts @ transform[:3, :3].T + transform[:3, 3]
    return {"pose": pose, "pose_fingers_swapped": swapped, "hand_pose": hand, "contacts": contacts}


def plan_outputs(result: Plan) -> dict[str, Any]:
    """The arrays of the .npz: table-frame grasps (DESIGN.md's prediction arrays), and the
    poses in the input frame."""
    p = result.prediction
    table = _frame_grasps(p, np.eye(4))
    out = {**p.arrays(), **{f"table_{k}": v for k, v in table.items()}}
    if result.camera_frame:
        cam = _frame_grasps(p, result.to_input)
        out.update({f"camera_{k}": v for k, v in cam.items()})
        out["table_to_camera"] = result.to_input
    return out


def write_plan(result: Plan, out_prefix: Path) -> tuple[Path, Path]:
    """<prefix>.npz and <prefix>.json, written atomically; returns both paths."""
    arrays = plan_outputs(result)
    npz, js = Path(f"{out_prefix}.npz"), Path(f"{out_prefix}.json")
    write_npz(npz, **arrays)
    frames = ["table"] + (["camera"] if result.camera_frame else [])
    grasps = []
    for i in range(len(result.prediction.scores)):
        g: dict[str, Any] = {
            "rank": i + 1,
            "score": float(arrays["scores"][i]),
            "width": float(arrays["widths"][i]),
        }
        for f in frames:
            g[f] = {
                "pose": arrays[f"{f}_pose"][i].round(6).tolist(),
                "pose_fingers_swapped": arrays[f"{f}_pose_fingers_swapped"][i].round(6).tolist(),
                "hand_pose": arrays[f"{f}_hand_pose"][i].round(6).tolist(),
                "contacts": arrays[f"{f}_contacts"][i].round(6).tolist(),
            }
        g["table"]["centre"] = arrays["centres"][i].round(6).tolist()
        g["table"]["quaternion_wxyz"] = arrays["quaternions_wxyz"][i].round(6).tolist()
        grasps.append(g)
    doc = {
        "cloud": result.source,
        "frames": frames,
        "conventions": (
            "metres; pose: 4x4 of the gripper frame (X closing axis, Z toward the palm, the "
            "gripper approaches along -Z) at the contacts' midpoint; pose_fingers_swapped: the "
            "same grasp with the fingers' order swapped (half a turn about Z); hand_pose: "
            "the gripper base frame 15 mm back along Z, as the simulator places it; "
            "quaternions scalar-first (w, x, y, z)"
        ),
        "inference_ms": round(1000 * result.prediction.seconds, 2),
        "table_to_camera": result.to_input.round(6).tolist() if result.camera_frame else None,
        "grasps": grasps,
    }
    write_text(js, json.dumps(doc, indent=1) + "\n")
    return npz, js


def record_plan(result: Plan, path: Path) -> Path:
    """A Rerun recording of the cloud and its grasps (table frame, coloured grey: not
    simulated)."""
    from l2g.recording import record_predictions

    p = result.prediction
    view = {"name": Path(result.source).name, "points": p.cloud, **p.arrays(), "sim_outcome": None}
    return record_predictions(path, [view])
