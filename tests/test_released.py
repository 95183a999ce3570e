"""The released benchmark's layout (l2g/data/released.py): fixtures written here in that exact
layout (OpenEXR depth, CameraInfo, candidates, labels, URDFs) for two shapes and one YCB
scene; the back-projection against a hand-built camera; the export -> import round trip of
the smoke set, scored on the round trip's views; each malformed input."""

from __future__ import annotations

import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import OpenEXR
import pytest
import trimesh
from typer.testing import CliRunner

from l2g.cli import app
from l2g.data.dataset import DataSet, read_npz, view_points
from l2g.data.released import (
    AUTHORS_SIZE,
    CAMERA_DTYPE,
    FAR,
    ReleasedError,
    _views,
    back_project,
    import_released,
    nearest_resize,
    read_camera_info,
)
from l2g.data.released_grasps import read_grasps
from l2g.data.render import Intrinsics, Renderer, look_at_poses
from l2g.grasp import canonical_contacts, contacts_to_pose, quat_wxyz_to_matrix, rotation_angle

QUAT = np.array([0.9, 0.1, -0.3, 0.2]) / np.linalg.norm([0.9, 0.1, -0.3, 0.2])  # wxyz


def write_exr(path: Path, depth: np.ndarray) -> None:
    d = depth.astype(np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {c: OpenEXR.Channel(d) for c in "RGB"}) as exr:
        exr.write(str(path))


def rotation(q: np.ndarray) -> np.ndarray:
    """The authors' QuaternionToMatrix (wxyz), written out."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * y * y - 2 * z * z, 2 * x * y - 2 * z * w, 2 * x * z + 2 * y * w],
        [2 * x * y + 2 * z * w, 1 - 2 * x * x - 2 * z * z, 2 * y * z - 2 * x * w],
        [2 * x * z - 2 * y * w, 2 * y * z + 2 * x * w, 1 - 2 * x * x - 2 * y * y],
    ])  # fmt: skip


def test_back_projection_matches_a_hand_built_camera():
    K = np.array([[500.0, 0, 3.5], [0, 400.0, 2.0], [0, 0, 1]])
    depth = np.full((6, 8), FAR, dtype=np.float32)
    depth[4, 6] = 0.5  # row 4, column 6
    position = np.array([0.1, -0.2, 0.6])
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation(QUAT), position
    camera = np.array([(6 - 3.5) * 0.5 / 500.0, -(4 - 2.0) * 0.5 / 400.0, -0.5])
    expected = rotation(QUAT) @ camera + position
    points, K_used, size = back_project(depth, K, pose, resolution=0)
    assert size == (8, 6) and np.allclose(K_used, K)
    # the FAR pixels leave the world box and are zeroed, then dropped with the table
    assert points.shape == (1, 3) and np.abs(points[0] - expected).max() < 1e-6
    # at the authors' 224 x 224: nearest-neighbour copies, the intrinsics scaled with them
    up, K_up, size = back_project(depth, K, pose, resolution=16)
    assert size == (16, 16) and np.isclose(K_up[0, 0], 500.0 * 16 / 8)
    assert np.isclose(K_up[1, 2], 2.0 * 16 / 6)
    hits = np.argwhere(nearest_resize(depth, 16) == np.float32(0.5))
    assert len(up) == len(hits) > 1
    for (row, col), p in zip(hits, up, strict=True):  # row-major, as the loader's meshgrid
        cam = np.array(
            [(col - K_up[0, 2]) * 0.5 / K_up[0, 0], -(row - K_up[1, 2]) * 0.5 / K_up[1, 1], -0.5]
        )
        assert np.abs(rotation(QUAT) @ cam + position - p).max() < 1e-6
    # OpenCV's INTER_NEAREST: source index floor(x * (1 / (size / W)))
    grid = np.arange(12.0).reshape(3, 4)
    assert nearest_resize(grid, 2).tolist() == [[0.0, 2.0], [4.0, 6.0]]


def _shape(root: Path, shape: str, mesh: trimesh.Trimesh, rng: np.random.Generator) -> dict:
    """One ShapeNetSem-8-style shape in the released layout; returns what was written."""
    intr = Intrinsics.from_fov(96, 72, 45.0)
    poses = look_at_poses(np.array([0.3, 2.0]), np.radians([40.0, 60.0]), np.array([0.5, 0.55]),
                          np.array([0.0, 0.0, 0.03]))  # fmt: skip
    images = root / "images" / shape
    images.mkdir(parents=True)
    info = np.zeros(len(poses), dtype=CAMERA_DTYPE)
    renderer = Renderer(mesh, table=True)
    for v, pose in enumerate(poses):
        depth = renderer.render(pose, intr)
        write_exr(images / f"render{v}Depth0001.exr", np.where(depth > 0, depth, FAR))
        w, x, y, z = _quat(pose[:3, :3])
        info[v] = (f"view{v}".encode(), pose[:3, 3], (w, x, y, z), intr.matrix.reshape(9))
    np.save(images / "CameraInfo.npy", info)
    n = 40
    contacts = rng.uniform(-0.03, 0.03, (n, 2, 3)) + [0, 0, 0.03]
    cos = rng.uniform(0, 1, n)
    success = rng.uniform(size=n) < 0.4
    centres, quats, widths = contacts_to_pose(contacts, cos)
    cand = root / "annotations" / "candidate"
    cand.mkdir(parents=True, exist_ok=True)
    z_axis = quat_wxyz_to_matrix(quats)[:, :, 2]
    for suffix, array in (("c", centres + 0.015 * z_axis), ("q", quats), ("d", widths),
                          ("contact", contacts), ("cos", cos)):  # fmt: skip
        np.save(cand / f"{shape}_{suffix}.npy", array)
    (root / "annotations" / "simulateResult").mkdir(parents=True, exist_ok=True)
    np.save(root / "annotations" / "simulateResult" / f"{shape}.npy", success)
    (root / "urdf").mkdir(exist_ok=True)
    mesh.export(root / "urdf" / f"{shape}.obj")
    (root / "urdf" / f"{shape}.urdf").write_text(
        f'<?xml version="1.0"?><robot name="{shape}"><link name="o"><inertial><mass value="0.1"/>'
        '<inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>'
        f'<visual><geometry><mesh filename="{shape}.obj"/></geometry></visual>'
        f'<collision><geometry><mesh filename="{shape}.obj"/></geometry></collision>'
        "</link></robot>"
    )
    return {"contacts": contacts, "cos": cos, "success": success, "poses": poses, "K": intr.matrix}


def _quat(matrix: np.ndarray) -> tuple[float, float, float, float]:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(matrix).as_quat()
    return w, x, y, z


@pytest.fixture
def released(tmp_path: Path) -> tuple[Path, dict]:
    root = tmp_path / "ShapeNetSem-8"
    rng = np.random.default_rng(0)
    written = {
        "boxA": _shape(root, "boxA", trimesh.creation.box((0.05, 0.04, 0.06)).apply_translation(
            (0, 0, 0.03)), rng),
        "canB": _shape(root, "canB", trimesh.creation.cylinder(0.03, 0.08).apply_translation(
            (0, 0, 0.04)), rng),
    }  # fmt: skip
    (root / "train_set.csv").write_text("boxA.obj\n")
    (root / "test_set.csv").write_text("canB.obj\n")
    return root, written


def test_import_is_lossless_against_the_arrays_written(released, tmp_path: Path):
    root, written = released
    report = import_released(root, tmp_path / "data" / "sn8", val_share=0.0)
    assert report["objects"] == 2 and report["skipped"] == []
    assert report["splits"] == {"train": 1, "val": 0, "test": 1}
    assert report["centre_check_mm"] < 1e-6  # the released centres, less 15 mm, are ours
    ds = DataSet(tmp_path / "data" / "sn8")
    for shape, w in written.items():
        g = read_npz(ds.grasps(shape))
        assert np.array_equal(g["contacts"], w["contacts"]) and np.array_equal(g["cos"], w["cos"])
        assert np.array_equal(g["success"], w["success"])
        views = read_npz(ds.views(shape))
        assert len(views["offsets"]) == 3 and tuple(views["image_size"]) == (AUTHORS_SIZE,) * 2
        for v in range(2):
            exr = root / "images" / shape / f"render{v}Depth0001.exr"
            with OpenEXR.File(str(exr), separate_channels=True) as f:
                depth = f.channels()["R"].pixels
            expected, _, _ = back_project(depth, w["K"], w["poses"][v])
            assert np.abs(view_points(views, v) - expected).max() < 1e-6
            assert len(expected) > 50 and (view_points(views, v)[:, 2] > 0.002).all()
        assert (ds.root / "urdf" / shape / "mesh0.obj").is_file() and ds.mesh(shape).is_file()
    assert read_camera_info(root / "images" / "boxA" / "CameraInfo.npy")[1][0].shape == (4, 4)


def test_a_ycb_scene_reads_its_clouds(tmp_path: Path):
    root = tmp_path / "ycb"
    rng = np.random.default_rng(1)
    _shape(
        root, "mug", trimesh.creation.box((0.04, 0.04, 0.05)).apply_translation((0, 0, 0.025)), rng
    )
    shutil.rmtree(root / "images")
    clouds = root / "point_clouds" / "mug"
    clouds.mkdir(parents=True)
    pcs = [rng.uniform(-0.05, 0.05, (300, 3)) + [0, 0, 0.05] for _ in range(3)]
    pcs[1][:10, 2] = 0.001  # table points: kept, as L2G's YCB loaders keep them
    for v, pc in enumerate(pcs):
        np.save(clouds / f"pc{v}.npy", pc)
    (root / "test_set.csv").write_text("mug.obj\n")
    import_released(root, tmp_path / "data" / "ycb")
    views = read_npz(DataSet(tmp_path / "data" / "ycb").views("mug"))
    for v, pc in enumerate(pcs):
        assert np.array_equal(view_points(views, v), pc.astype(np.float32))


def test_a_test_only_scene_without_annotations_is_scored_in_simulation_alone(tmp_path: Path):
    """YCB-76 is annotated only on its YCB-8 subset: in a test-only import a shape with no
    annotation file gets an empty grasps file and is marked, so its views count for the
    simulation metrics and not for the rule-based ones; elsewhere it is skipped."""
    root = tmp_path / "ycb"
    rng = np.random.default_rng(2)
    for shape in ("mug", "peach"):
        _shape(root, shape, trimesh.creation.box((0.04, 0.04, 0.05)).apply_translation(
            (0, 0, 0.025)), rng)  # fmt: skip
    for path in (root / "annotations").rglob("peach*.npy"):
        path.unlink()
    (root / "test_set.csv").write_text("mug.obj\npeach.obj\n")
    report = import_released(root, tmp_path / "data" / "ycb", test_only=True)
    assert report["objects"] == 2 and not report["skipped"]
    ds = DataSet(tmp_path / "data" / "ycb")
    marked = {o["id"]: o.get("annotated", True) for o in ds.objects("test")}
    assert marked == {"mug": True, "peach": False}
    grasps = read_npz(ds.grasps("peach"))
    assert grasps["contacts"].shape == (0, 2, 3) and grasps["success"].dtype == bool
    report = import_released(root, tmp_path / "data" / "strict")
    assert [s["id"] for s in report["skipped"]] == ["peach"]
    assert "peach_contact.npy: missing" in report["skipped"][0]["reason"]


def test_malformed_shapes_are_skipped_with_their_reason(released, tmp_path: Path):
    root, _ = released
    (root / "images" / "boxA" / "render1Depth0001.exr").write_bytes(b"not an exr")
    (root / "train_set.csv").write_text("boxA.obj\nghost.obj\n")
    np.save(root / "annotations" / "candidate" / "canB_cos.npy", np.zeros(3))
    with pytest.raises(ReleasedError, match="no shape could be read"):
        import_released(root, tmp_path / "data" / "bad")
    out = CliRunner().invoke(app, ["data", "import-released", str(root), "--name", "bad",
                                   "--data-root", str(tmp_path / "data")])  # fmt: skip
    assert out.exit_code == 2 and "no shape could be read (3 skipped)" in out.output
    (root / "train_set.csv").unlink()
    (root / "test_set.csv").unlink()
    with pytest.raises(ReleasedError, match="no train_set.csv or test_set.csv"):
        import_released(root, tmp_path / "data" / "bad")
    reasons = {}
    for shape in ("boxA", "canB", "ghost"):
        try:
            _views(root, shape, 224)
            read_grasps(root, shape)
        except ReleasedError as err:
            reasons[shape] = str(err)
    assert "render1Depth0001.exr: not a readable OpenEXR depth map" in reasons["boxA"]
    assert "canB_contact.npy" in reasons["canB"] and "do not describe one list" in reasons["canB"]
    assert "images/ghost/CameraInfo.npy: missing" in reasons["ghost"]


@pytest.mark.slow
def test_export_then_import_gives_the_same_set_and_the_same_scores(
    smoke_repo: Path, tmp_path: Path
):
    from l2g.evaluation.score import score_set
    from l2g.params import load_config
    from tests.conftest import SMOKE_DATA, SMOKE_PARAMS

    source = smoke_repo / SMOKE_DATA / "synthetic"
    out = CliRunner().invoke(app, ["data", "export-released", "synthetic", str(tmp_path / "rel"),
                                   "--data-root", str(smoke_repo / SMOKE_DATA)])  # fmt: skip
    assert out.exit_code == 0, out.output
    assert (tmp_path / "rel" / "val_set.csv").is_file()
    out = CliRunner().invoke(app, ["data", "import-released", str(tmp_path / "rel"), "--name",
                                   "back", "--resolution", "0", "--data-root",
                                   str(tmp_path / "data"), "--reports-root",
                                   str(tmp_path / "reports")])  # fmt: skip
    assert out.exit_code == 0, out.output
    a, b = DataSet(source), DataSet(tmp_path / "data" / "back")
    assert sorted((o["id"], o["split"]) for o in a.objects()) == sorted(
        (o["id"], o["split"]) for o in b.objects()
    )
    for obj in a.objects():
        va, vb = read_npz(a.views(obj["id"])), read_npz(b.views(obj["id"]))
        assert np.array_equal(va["offsets"], vb["offsets"])
        assert np.abs(va["points"] - vb["points"]).max() < 1e-6
        assert np.allclose(va["camera_poses"], vb["camera_poses"], atol=1e-9)
        ga, gb = read_npz(a.grasps(obj["id"])), read_npz(b.grasps(obj["id"]))
        # the pairs as the authors' getOrientation2 reads them: a horizontal one swapped
        assert np.array_equal(
            canonical_contacts(ga["contacts"]), canonical_contacts(gb["contacts"])
        )
        for key in ("cos", "success", "centres", "widths"):
            assert np.allclose(ga[key], gb[key], atol=1e-12), key
        assert np.degrees(rotation_angle(ga["quats_wxyz"], gb["quats_wxyz"])).max() < 1e-4
    report = json.loads((tmp_path / "reports" / "data" / "objects-back.json").read_text())
    assert report["centre_check_mm"] < 1e-6
    # the same grasps on the round trip's set score as on the original (its URDFs copied)
    config = load_config(smoke_repo / SMOKE_PARAMS)
    preds = smoke_repo / SMOKE_DATA / "eval" / "l2g-0" / "synthetic" / "predictions"
    args = (config.evaluate, config.train.visible_radius)
    here, _ = score_set(preds, smoke_repo / SMOKE_DATA, "synthetic", *args)
    there, _ = score_set(preds, tmp_path / "data", "back", *args)
    for key in ("sim_success", "rule_success", "coverage", "views_without_grasps"):
        assert here[key] == there[key], key
    busy = CliRunner().invoke(app, ["data", "export-released", "synthetic", str(tmp_path / "rel"),
                                    "--data-root", str(smoke_repo / SMOKE_DATA)])  # fmt: skip
    assert busy.exit_code == 2 and "not empty" in busy.output


RELEASED_SMOKE = """\
extends: smoke
profile: released-smoke
paths: {data: data/profiles/released-smoke, reports: reports/profiles/released-smoke}
data:
  generate: []
  released:
    synthetic: {path: released/ShapeNetSem-8, resolution: 0, val_share: 0.1, test_only: false}
    external: {path: released/YCB-76, resolution: 224, val_share: 0.0, test_only: true,
               crop: false}
train: {deco_models: []}
studies: {ablation: [], models: [], fraction_models: [], m: [], nn: []}
"""


def as_the_authors_wrote_it(folder: Path, ycb: bool) -> None:
    """An exported folder rewritten the way the authors' generators left theirs: URDFs with
    an empty first line and their meshes in ../processed/ (GPNet-simulator); candidate/_c
    with the simulator's +15 mm along _q's Z (GPNet's generator) and the un-offset
    candidate_contact_v2/ for every other shape only; "<id>.obj" lines in train_set.csv.
    ycb: the views as point_clouds/<id>/pc<v>.npy with 50 table points each (z = 0), the
    CameraInfo kept and no depth map (L2G's YCB-76)."""
    (folder / "processed").mkdir()
    for i, urdf in enumerate(sorted((folder / "urdf").glob("*.urdf"))):
        tree, moved = ET.parse(urdf), {}
        for mesh in tree.iter("mesh"):
            old = mesh.get("filename")
            if old not in moved:
                moved[old] = f"{urdf.stem}_{len(moved)}.obj"
                shutil.move(urdf.parent / old, folder / "processed" / moved[old])
            mesh.set("filename", f"../processed/{moved[old]}")
        urdf.write_text("\n" + ET.tostring(tree.getroot(), xml_declaration=True).decode())
        shutil.rmtree(urdf.parent / urdf.stem)
        cand = folder / "annotations" / "candidate"
        q = np.load(cand / f"{urdf.stem}_q.npy")
        c = np.load(cand / f"{urdf.stem}_c.npy") + 0.015 * quat_wxyz_to_matrix(q)[:, :, 2]
        np.save(cand / f"{urdf.stem}_c.npy", c)
        if i % 2:
            for path in (folder / "annotations" / "candidate_contact_v2").glob(f"{urdf.stem}_*"):
                path.unlink()
    if (folder / "train_set.csv").is_file():
        lines = (folder / "train_set.csv").read_text().split()
        (folder / "train_set.csv").write_text("".join(f"{s}.obj\n" for s in lines))
    if ycb:
        from l2g.data.released import read_camera_info

        for images in sorted((folder / "images").iterdir()):
            info = read_camera_info(images / "CameraInfo.npy")
            for v, (pose, K, _) in sorted(info.items()):
                exr = images / f"render{v}Depth0001.exr"
                with OpenEXR.File(str(exr), separate_channels=True) as f:
                    depth = f.channels()["R"].pixels
                points, _, _ = back_project(depth, K, pose, resolution=0)
                table = np.c_[np.linspace(-0.1, 0.1, 50), np.zeros(50), np.zeros(50)]
                (folder / "point_clouds" / images.name).mkdir(parents=True, exist_ok=True)
                np.save(folder / "point_clouds" / images.name / f"pc{v}.npy",
                        np.concatenate([points, table]))  # fmt: skip
                exr.unlink()


@pytest.mark.slow
def test_the_released_profile_runs_the_chain_on_imported_sets(smoke_repo: Path, tmp_path: Path):
    """profiles/released.yaml's data section on the smoke profile's sizes: the smoke sets
    written in the released layout, then the chain from the import stage to the report in
    a user's clone, as `l2g-exp repro --profile` runs it."""
    import yaml

    from tests.conftest import SMOKE_DATA, run, user_clone

    repo = user_clone(tmp_path / "repo")
    for role, folder in (("synthetic", "ShapeNetSem-8"), ("external", "YCB-76")):
        out = CliRunner().invoke(app, ["data", "export-released", role,
                                       str(repo / "released" / folder),
                                       "--data-root", str(smoke_repo / SMOKE_DATA)])  # fmt: skip
        assert out.exit_code == 0, out.output
        as_the_authors_wrote_it(repo / "released" / folder, ycb=role == "external")
    assert next((repo / "released/ShapeNetSem-8/urdf").glob("*.urdf")).read_text()[0] == "\n"
    shipped = yaml.safe_load((repo / "profiles" / "released.yaml").read_text())["data"]
    profile = yaml.safe_load(RELEASED_SMOKE)
    assert {r: c["path"] for r, c in shipped["released"].items()} == {
        r: c["path"] for r, c in profile["data"]["released"].items()
    } and shipped["generate"] == profile["data"]["generate"]
    (tmp_path / "released-smoke.yaml").write_text(RELEASED_SMOKE)
    run(["l2g-exp", "repro", "--profile", str(tmp_path / "released-smoke.yaml")], repo)

    data, reports = repo / "data/profiles/released-smoke", repo / "reports/profiles/released-smoke"
    stages = yaml.safe_load((reports / "dvc.lock").read_text())["stages"]
    assert {"import_released@synthetic", "import_released@external"} <= set(stages)
    assert not [s for s in stages if s.split("@")[0] in ("objects", "render", "annotate")]
    status = run(["git", "status", "--porcelain", "--untracked-files=normal"], repo).stdout
    assert status.split() == ["??", "reports/profiles/"]  # the default's files as they were
    # the sets as released: the synthetic one lossless at resolution 0, the external all test
    a, b = DataSet(smoke_repo / SMOKE_DATA / "synthetic"), DataSet(data / "synthetic")
    assert sorted((o["id"], o["split"]) for o in a.objects()) == sorted(
        (o["id"], o["split"]) for o in b.objects()
    )
    obj = a.objects("test")[0]["id"]
    assert np.abs(read_npz(a.views(obj))["points"] - read_npz(b.views(obj))["points"]).max() < 1e-6
    external = DataSet(data / "external").objects()
    assert external and {o["split"] for o in external} == {"test"}
    assert {(o["views_from"], str(o["model_input"])) for o in external} == {
        ("point_clouds", "{'shelf': False, 'crop': False}")
    }
    imported = json.loads((reports / "data" / "objects-synthetic.json").read_text())
    n = len(a.objects())
    assert imported["centre_offset"] == {"15mm": n // 2, "none": n - n // 2, "neither": 0}
    assert imported["annotations"] == {"candidate": n // 2, "candidate_contact_v2": n - n // 2}
    assert imported["q_check"]["grasps_over_tol"] == 0 and imported["centre_check_mm"] < 1e-6
    for obj in a.objects():  # the grasps as the set had them: the same poses
        ga, gb = read_npz(a.grasps(obj["id"])), read_npz(b.grasps(obj["id"]))
        assert np.allclose(ga["centres"], gb["centres"], atol=1e-12)
        assert np.degrees(rotation_angle(ga["quats_wxyz"], gb["quats_wxyz"])).max() < 1e-4
    # trained on the imported train split, tested on its test list and on the unseen set
    metrics = json.loads((reports / "metrics" / "l2g-0-synthetic.json").read_text())
    assert sorted(metrics["objects"]) == sorted(o["id"] for o in a.objects("test"))
    assert metrics["views"] == 2 * len(metrics["objects"])  # every view of each (smoke: 2)
    tables = (reports / "tables.md").read_text()
    assert "## Table I: released ShapeNetSem-8, the shapes of its test list" in tables
    assert "## Table II: released YCB-76, every shape a test object" in tables
    data_md = (reports / "data.md").read_text()
    assert "Imported from the released layout" in data_md
    assert f"({n // 2} with it, {n - n // 2} without, 0 neither)" in data_md
    assert (reports / "figures" / "qualitative-external.png").is_file()
    claims = (reports / "claims.md").read_text()  # YCB-76 is no longer among the not reproduced
    assert "Table I, GraspNet row" in claims and "Table II (right), YCB-76" not in claims
