"""`l2g-exp predict` on a small checkpoint made here: both quaternion orders and the pre-grasp
(checked against scipy's x, y, z, w rotations), the message when no grasp passes the
threshold, one-line errors with exit code 2, and writes that leave nothing half-done."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

import l2g.evaluation.planner as P
from l2g.cli import app
from l2g.config import EncoderConfig, L2GModelConfig, ModelConfig
from l2g.data.dataset import read_npz
from l2g.evaluation.evaluate import Prediction
from l2g.tracking.recording import entity_paths, verify_rrd
from l2g.training.build import build_model
from l2g.training.checkpoints import CHECKPOINT_FORMAT, CHECKPOINT_VERSION, save_checkpoint

TINY_MODEL = ModelConfig(
    points=256,
    encoder=EncoderConfig(npoint_factor=0.125, width_factor=0.25),
    l2g=L2GModelConfig(m=16, nn=8),
)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained tiny L2G saved as `l2g-exp train` saves one; its regressor's last layer
    zeroed, so that every second contact is the normalised box's centre and the grasps on
    the box's lower half fit the gripper (untrained, the authors' init puts the second
    contacts at the box's corners, wider than any gripper)."""
    torch.manual_seed(0)
    net = build_model("l2g", TINY_MODEL)
    with torch.no_grad():
        net.regressor.c2_head[-1].weight.zero_()
        net.regressor.c2_head[-1].bias.zero_()
    path = tmp_path_factory.mktemp("run") / "checkpoint.pt"
    save_checkpoint(
        path,
        {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "model": "l2g",
            "model_config": json.loads(json.dumps(dataclasses.asdict(TINY_MODEL))),
            "step": 0,
            "state_dict": net.state_dict(),
        },
    )
    return path


def box_cloud(rng: np.random.Generator, n: int = 2000) -> np.ndarray:
    """(n, 3) points on the sides and top of a 6 x 4 x 10 cm box standing on z = 0."""
    face = rng.integers(0, 5, n)
    p = rng.uniform(-1, 1, (n, 3)) * [0.03, 0.02, 0.05] + [0, 0, 0.05]
    p[face == 0, 0], p[face == 1, 0] = 0.03, -0.03
    p[face == 2, 1], p[face == 3, 1] = 0.02, -0.02
    p[face == 4, 2] = 0.1
    return p


@pytest.fixture
def cloud(tmp_path: Path) -> Path:
    path = tmp_path / "box.npy"
    np.save(path, box_cloud(np.random.default_rng(0)))
    return path


def predict(*args: str):
    return CliRunner().invoke(app, ["predict", *args, "--device", "cpu"])


def test_both_quaternion_orders_and_the_pregrasp(checkpoint: Path, cloud: Path, tmp_path: Path):
    rrd = tmp_path / "plan.rrd"
    out = predict(str(cloud), "--model", str(checkpoint), "--score-min", "0",
                  "--pregrasp-distance", "0.12", "--rrd", str(rrd))  # fmt: skip
    assert out.exit_code == 0, out.output
    a = read_npz(tmp_path / "box.grasps.npz")
    n = len(a["scores"])
    assert n > 0 and f"{n} grasps" in out.output
    for key, shape in (("centres", (n, 3)), ("quaternions_wxyz", (n, 4)), ("widths", (n,))):
        assert a[key].shape == shape  # the prediction contract
    assert (np.diff(a["scores"]) <= 0).all()
    np.testing.assert_array_equal(a["quaternions_xyzw"], a["quaternions_wxyz"][:, [1, 2, 3, 0]])
    pose = a["table_pose"]
    # scipy reads (x, y, z, w), as ROS and MoveIt: the same rotation as the pose's matrix
    np.testing.assert_allclose(
        Rotation.from_quat(a["quaternions_xyzw"]).as_matrix(), pose[:, :3, :3], atol=1e-9
    )
    np.testing.assert_allclose(pose[:, :3, 3], a["centres"])
    pre = a["table_pregrasp_pose"]
    np.testing.assert_allclose(pre[:, :3, :3], pose[:, :3, :3])
    np.testing.assert_allclose(pre[:, :3, 3] - pose[:, :3, 3], 0.12 * pose[:, :3, 2], atol=1e-12)
    assert (pre[:, 2, 3] >= pose[:, 2, 3]).all()  # Z_z >= 0: the approach (-Z) comes from above
    assert float(a["pregrasp_distance"]) == 0.12 and a["cloud"].shape == (256, 3)

    doc = json.loads((tmp_path / "box.grasps.json").read_text())
    assert doc["approach_axis"] == "-Z" and doc["pregrasp_distance"] == 0.12
    assert doc["cloud"] == str(cloud.resolve()) and doc["frames"] == ["table"]
    g = doc["grasps"][0]["table"]
    r = Rotation.from_quat(g["quaternion_xyzw"]).as_matrix()
    np.testing.assert_allclose(r, np.array(g["pose"])[:3, :3], atol=1e-5)
    w, x, y, z = g["quaternion_wxyz"]
    assert [x, y, z, w] == g["quaternion_xyzw"]
    np.testing.assert_allclose(
        np.array(g["pregrasp_pose"])[:3, 3], np.add(g["centre"], 0.12 * r[:, 2]), atol=2e-6
    )
    verify_rrd(rrd)
    assert {"cloud", "approach", "grasps/top_010", "grasps/top_100"} <= entity_paths(rrd)
    assert f"recording -> {rrd}" in out.output


def test_camera_frame_quaternions(checkpoint: Path, tmp_path: Path):
    rng = np.random.default_rng(1)
    table = np.c_[rng.uniform(-0.3, 0.3, (6000, 2)), rng.normal(0, 0.0005, 6000)]
    scene = np.concatenate([box_cloud(rng) + [0.02, -0.01, 0], table])
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    path = tmp_path / "scan.npy"
    np.save(path, (scene - [0.0, 0.0, 0.5]) @ rot)  # world -> a tilted camera's coordinates
    out = predict(str(path), "--model", str(checkpoint), "--score-min", "0", "--camera-frame")
    assert out.exit_code == 0, out.output
    a = read_npz(tmp_path / "scan.grasps.npz")
    assert len(a["scores"]) > 0
    t = a["table_to_camera"]
    np.testing.assert_allclose(t[None] @ a["table_pose"], a["camera_pose"], atol=1e-9)
    np.testing.assert_allclose(
        Rotation.from_quat(a["camera_quaternions_xyzw"]).as_matrix(),
        a["camera_pose"][:, :3, :3],
        atol=1e-9,
    )
    np.testing.assert_allclose(a["camera_centres"], a["camera_pose"][:, :3, 3])
    np.testing.assert_allclose(t[None] @ a["table_pregrasp_pose"], a["camera_pregrasp_pose"],
                               atol=1e-9)  # fmt: skip
    doc = json.loads((tmp_path / "scan.grasps.json").read_text())
    assert doc["frames"] == ["table", "camera"]
    g = doc["grasps"][0]["camera"]
    assert set(g) >= {"centre", "quaternion_wxyz", "quaternion_xyzw", "pose", "pregrasp_pose"}


def test_no_grasp_passes_the_threshold(checkpoint: Path, cloud: Path, tmp_path: Path):
    every = predict(str(cloud), "--model", str(checkpoint), "--score-min", "0",
                    "--out", str(tmp_path / "all"))  # fmt: skip
    assert every.exit_code == 0, every.output
    best = json.loads((tmp_path / "all.json").read_text())["best_score"]
    assert best == read_npz(tmp_path / "all.npz")["scores"][0] and best < 1.0
    out = predict(str(cloud), "--model", str(checkpoint), "--score-min", "1")
    assert out.exit_code == 0, out.output
    assert "0 grasps" in out.output and "no grasp scored at least 1 (--score-min)" in out.output
    assert f"scored {best:.3f}" in out.output
    assert f"--score-min {np.floor(100 * best) / 100:.2f}" in out.output
    doc = json.loads((tmp_path / "box.grasps.json").read_text())
    assert doc["grasps"] == [] and doc["best_score"] == best and doc["score_min"] == 1.0
    assert read_npz(tmp_path / "box.grasps.npz")["scores"].shape == (0,)


def _empty_plan(best: float | None) -> P.Plan:
    z = np.zeros
    p = Prediction(z((0, 3)), z((0, 4)), z(0), z(0), z((0, 2, 3)), z(0), z((5, 3)), 0.01)
    return P.Plan(p, np.eye(4), "c.npy", False, 0.5, best, 0 if best is None else 7)


def test_no_grasp_messages():
    assert "--score-min 0.31" in P.no_grasp_message(_empty_plan(0.3172))
    assert "--score-min 0.004" in P.no_grasp_message(_empty_plan(0.004))  # not 0.00
    assert "proposed none" in P.no_grasp_message(_empty_plan(None))


def error_line(out) -> str:
    """The one line a refused command prints (exit code 2)."""
    assert out.exit_code == 2, out.output
    lines = out.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), out.output
    return lines[0]


def test_bad_inputs_are_one_line_errors(checkpoint: Path, cloud: Path, tmp_path: Path):
    model = ["--model", str(checkpoint)]
    line = error_line(CliRunner().invoke(app, ["predict", str(cloud), *model, "--device", "tpu"]))
    assert "--device tpu: unknown device" in line and "cpu" in line
    a_file = tmp_path / "notes.txt"
    a_file.write_text("x")
    line = error_line(predict(str(cloud), *model, "--out", str(a_file / "sub" / "plan")))
    assert f"{a_file} is a file, not a folder" in line
    line = error_line(predict(str(cloud), *model, "--rrd", str(a_file / "plan.rrd")))
    assert "--rrd" in line and "is a file" in line
    assert "ends in .rrd" in error_line(predict(str(cloud), *model, "--rrd", str(a_file)))
    assert "--score-min 1.5" in error_line(predict(str(cloud), *model, "--score-min", "1.5"))
    line = error_line(predict(str(cloud), *model, "--pregrasp-distance", "-0.1"))
    assert "--pregrasp-distance -0.1" in line
    assert "--seed -1" in error_line(predict(str(cloud), *model, "--seed", "-1"))
    assert "no checkpoint found" in error_line(predict(str(cloud), "--model", "nowhere"))
    missing = tmp_path / "missing.ply"
    assert f"{missing}: no such file" in error_line(predict(str(missing), *model))
    # nothing was written by any of them
    assert sorted(p.name for p in tmp_path.iterdir()) == ["box.npy", "notes.txt"]


def test_a_cloud_with_no_surface_and_a_diverged_checkpoint_are_refused(
    checkpoint: Path, tmp_path: Path
):
    model = ["--model", str(checkpoint)]
    one = tmp_path / "one.npy"
    np.save(one, np.tile([[0.0, 0.0, 0.05]], (2000, 1)))
    line = error_line(predict(str(one), *model))
    assert f"{one}: only 1 distinct points of 2000" in line
    t = np.linspace(-0.05, 0.05, 2000)
    line_cloud = tmp_path / "line.npy"
    np.save(line_cloud, np.stack([t, 0 * t, 0.02 + 0 * t], axis=1))
    assert f"{line_cloud}: the points lie on a line" in error_line(predict(str(line_cloud), *model))
    flat = tmp_path / "flat.npy"  # a thin sheet seen face on is a surface
    rng = np.random.default_rng(0)
    np.save(flat, np.c_[rng.uniform(-0.03, 0.03, (500, 2)), np.full(500, 0.04)])
    assert predict(str(flat), *model).exit_code == 0
    payload = torch.load(checkpoint, weights_only=True)
    key = next(iter(payload["state_dict"]))
    payload["state_dict"][key] = torch.full_like(payload["state_dict"][key], float("nan"))
    diverged = tmp_path / "diverged.pt"
    save_checkpoint(diverged, payload)
    line = error_line(predict(str(flat), "--model", str(diverged)))
    assert f"{diverged}: its weights are not finite (1 tensors hold NaN or inf" in line


@pytest.mark.skipif(torch.cuda.is_available(), reason="the machine has a GPU")
def test_cuda_without_a_gpu_is_refused(checkpoint: Path, cloud: Path):
    out = CliRunner().invoke(app, ["predict", str(cloud), "--model", str(checkpoint),
                                   "--device", "cuda"])  # fmt: skip
    assert "--device cuda: no CUDA device" in error_line(out)


def test_check_device():
    assert P.check_device("cpu") == torch.device("cpu")
    assert P.check_device("auto").type in ("cpu", "cuda")
    for bad in ("tpu", "mps", "cuda:x", ""):
        with pytest.raises(ValueError, match="unknown device"):
            P.check_device(bad)


def test_output_prefix(tmp_path: Path):
    cloud = tmp_path / "scans" / "mug.ply"
    assert P.output_prefix(cloud, None) == tmp_path / "scans" / "mug.grasps"
    assert P.output_prefix(cloud, tmp_path) == tmp_path / "mug.grasps"  # a folder
    assert P.output_prefix(cloud, tmp_path / "a" / "b.json") == tmp_path / "a" / "b"
    (tmp_path / "taken.npz").mkdir()
    with pytest.raises(ValueError, match="a folder stands there"):
        P.output_prefix(cloud, tmp_path / "taken")


def test_a_failed_write_keeps_the_previous_pair(
    checkpoint: Path, cloud: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    assert predict(str(cloud), "--model", str(checkpoint), "--score-min", "0").exit_code == 0
    files = [tmp_path / "box.grasps.npz", tmp_path / "box.grasps.json"]
    before = [f.read_bytes() for f in files]

    def crash(*args, **kwargs):
        raise OSError(28, "No space left on device", str(tmp_path / "box.grasps.json"))

    monkeypatch.setattr(Path, "write_text", crash)
    out = predict(str(cloud), "--model", str(checkpoint), "--score-min", "0.2")
    assert "No space left on device" in error_line(out)
    assert [f.read_bytes() for f in files] == before  # the .npz was not replaced either
    assert sorted(p.name for p in tmp_path.iterdir()) == ["box.grasps.json", "box.grasps.npz",
                                                          "box.npy"]  # fmt: skip
