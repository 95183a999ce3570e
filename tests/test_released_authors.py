"""The released data as the authors' own code writes it (l2g/data/released.py): fixtures made
the way GPNet's generator and get_contact_cos.py, GPNet-simulator's URDFs and L2G's YCB
loaders make and read them, one per point of issue 31, each imported and compared with what
the authors' loaders produce on the same files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenEXR
import pybullet as pb
import pytest
import trimesh

from l2g.data.dataset import DataSet, read_npz
from l2g.data.released import (
    AUTHORS_SIZE,
    CAMERA_DTYPE,
    FAR,
    ReleasedError,
    export_released,
    import_released,
    nearest_resize,
)
from l2g.data.released_grasps import authors_frame
from l2g.data.render import Intrinsics, Renderer, look_at_poses
from l2g.grasp import (
    canonical_contacts,
    contacts_to_pose,
    grasp_frame,
    matrix_to_quat_wxyz,
    rotation_angle,
)
from l2g.io import write_npz
from tests.test_released import rotation

AUTHORS_URDF = """
<?xml version="1.0"?>
<robot name="{shape}">
\t<link name="base">
\t\t<collision>
\t\t\t<geometry>
\t\t\t\t<mesh filename="{mesh}"/>
\t\t\t</geometry>
\t\t\t<origin xyz="0 0 0"/>
\t\t</collision>
\t\t<inertial>
\t\t\t<mass value="0.00143109055385282"/>
\t\t\t<inertia ixx = "0.001" ixy = "0" ixz = "0"  iyy = "0.001" iyz = "0" izz = "0.001" />
\t\t\t<origin xyz="0 0 0.03"/>
\t\t</inertial>
\t</link>
</robot>"""  # GPNet-simulator's gpnet_data/urdf/<id>.urdf: an empty first line, tabs


def write_exr(path: Path, depth: np.ndarray, half: bool = False) -> None:
    d = (
        np.where(depth < 65504, depth, np.inf).astype(np.float16)
        if half
        else depth.astype(np.float32)
    )
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {c: OpenEXR.Channel(d) for c in "RGB"}) as exr:
        exr.write(str(path))


def authors_urdf(root: Path, shape: str, mesh: trimesh.Trimesh, name: str = "") -> None:
    """urdf/<shape>.urdf naming ../processed/<shape>.obj (or `name`), as GPNet ships them."""
    (root / "processed").mkdir(parents=True, exist_ok=True)
    (root / "urdf").mkdir(parents=True, exist_ok=True)
    mesh.export(root / "processed" / f"{shape}.obj")
    text = AUTHORS_URDF.format(shape=shape, mesh=name or f"../processed/{shape}.obj")
    (root / "urdf" / f"{shape}.urdf").write_text(text)


def authors_views(
    root: Path, shape: str, mesh: trimesh.Trimesh, size=(96, 72), half=False
) -> tuple[np.ndarray, np.ndarray]:
    """images/<shape>/: CameraInfo.npy and render<v>Depth0001.exr (half or float) of two
    views; returns the poses (V, 4, 4) and K."""
    intr = Intrinsics.from_fov(size[0], size[1], 45.0)
    poses = look_at_poses(np.array([0.3, 2.0]), np.radians([40.0, 60.0]), np.array([0.5, 0.55]),
                          np.array([0.0, 0.0, 0.03]))  # fmt: skip
    images = root / "images" / shape
    images.mkdir(parents=True)
    info = np.zeros(len(poses), dtype=CAMERA_DTYPE)
    renderer = Renderer(mesh, table=True)
    for v, pose in enumerate(poses):
        depth = renderer.render(pose, intr)
        write_exr(images / f"render{v}Depth0001.exr", np.where(depth > 0, depth, FAR), half)
        info[v] = (f"view{v}".encode(), pose[:3, 3], matrix_to_quat_wxyz(pose[:3, :3]),
                   intr.matrix.reshape(9))  # fmt: skip
    np.save(images / "CameraInfo.npy", info)
    return poses, intr.matrix


def box(shape: tuple[float, float, float] = (0.05, 0.04, 0.06)) -> trimesh.Trimesh:
    return trimesh.creation.box(shape).apply_translation((0, 0, shape[2] / 2))


def _pybullet_aabb(urdf: Path) -> np.ndarray:
    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(urdf), physicsClientId=cid)
        return np.array(pb.getAABB(body, -1, physicsClientId=cid))
    finally:
        pb.disconnect(cid)


# ------------------------------------------------------------------------------- URDFs


def test_the_authors_urdfs_import_as_pybullet_loads_them(tmp_path: Path):
    """Point 1: an empty line before <?xml and the mesh in ../processed/, as all 226 URDFs of
    GPNet and GPNet-simulator; a mesh path that leaves the released folder is refused."""
    root = tmp_path / "ShapeNetSem-8"
    for shape, size in (("box000", (0.05, 0.04, 0.06)), ("box001", (0.03, 0.06, 0.05))):
        authors_urdf(root, shape, box(size))
        authors_views(root, shape, box(size))
        _annotations(root, shape, np.random.default_rng(0))
    assert (root / "urdf" / "box000.urdf").read_text().startswith("\n<?xml")
    authored = _pybullet_aabb(root / "urdf" / "box000.urdf")  # pybullet reads it as it is
    (root / "test_set.csv").write_text("box000\nbox001\n")
    report = import_released(root, tmp_path / "data" / "sn8")
    assert report["objects"] == 2 and report["skipped"] == []
    ds = DataSet(tmp_path / "data" / "sn8")
    assert np.allclose(_pybullet_aabb(ds.urdf("box000")), authored, atol=1e-9)
    assert np.allclose(authored[1] - authored[0], (0.05, 0.04, 0.06), atol=0.01)  # the box
    assert (ds.root / "urdf" / "box000" / "mesh0.obj").is_file() and ds.mesh("box000").is_file()

    outside = tmp_path / "elsewhere.obj"
    box().export(outside)
    text = AUTHORS_URDF.format(shape="box001", mesh="../../elsewhere.obj")
    (root / "urdf" / "box001.urdf").write_text(text)
    report = import_released(root, tmp_path / "data" / "out")
    assert [s["id"] for s in report["skipped"]] == ["box001"]
    reason = report["skipped"][0]["reason"]
    assert "box001.urdf: mesh '../../elsewhere.obj' is outside the released folder" in reason


def _annotations(root: Path, shape: str, rng: np.random.Generator, n: int = 30) -> None:
    """Placeholder candidates (replaced by the generator's in the orientation fixture)."""
    cand = root / "annotations" / "candidate"
    cand.mkdir(parents=True, exist_ok=True)
    contacts = rng.uniform(-0.03, 0.03, (n, 2, 3)) + [0, 0, 0.03]
    np.save(cand / f"{shape}_contact.npy", contacts)
    np.save(cand / f"{shape}_cos.npy", rng.uniform(0, 1, n))
    (root / "annotations" / "simulateResult").mkdir(parents=True, exist_ok=True)
    np.save(root / "annotations" / "simulateResult" / f"{shape}.npy", rng.uniform(size=n) < 0.5)


# ------------------------------------------------------------------------ depth resize


def test_the_resize_is_opencv_nearest_for_every_side():
    """Point 7: cv2.resize(..., INTER_NEAREST) picks source pixel floor(x * (1 / (224 / W))),
    checked against OpenCV itself for every side 16..2048 (columns and rows)."""
    cv2 = pytest.importorskip("cv2")
    for side in range(16, 2049):
        line = np.arange(side, dtype=np.float32)
        nearest = cv2.INTER_NEAREST
        want = cv2.resize(np.stack([line, line]), (AUTHORS_SIZE, 2), interpolation=nearest)
        assert np.array_equal(nearest_resize(line[None], AUTHORS_SIZE)[0], want[0]), side
        rows = cv2.resize(np.stack([line, line], axis=1), (2, AUTHORS_SIZE), interpolation=nearest)
        assert np.array_equal(nearest_resize(line[:, None], AUTHORS_SIZE)[:, 0], rows[:, 0]), side


def test_the_resize_picks_opencvs_pixel_where_x_w_over_224_does_not():
    """The hand case: at W = 800, destination column 35 takes source column 124 in OpenCV
    (35 * (1 / 0.28) = 124.99999999999999), not 125 (35 * (800 / 224) = 125.0)."""
    line = np.arange(800, dtype=np.float32)[None]
    assert nearest_resize(line, AUTHORS_SIZE)[0, 35] == 124.0
    assert np.floor(35 * (800 / 224)) == 125.0


# ---------------------------------------------------------------------------- split lists


def test_split_lists_are_read_in_both_forms_and_written_with_bare_ids(tmp_path: Path):
    """Point 5: GPNet's lists and the evaluator's test_set.csv hold bare ids (the evaluator
    takes csv.reader's row[0], never splitting on '.'); others write "<id>.obj"."""
    import csv

    root = tmp_path / "rel"
    for shape in ("box000", "box001", "box002"):
        authors_urdf(root, shape, box())
        authors_views(root, shape, box())
        _annotations(root, shape, np.random.default_rng(1))
    (root / "train_set.csv").write_text("box000.obj\nbox002\n")
    (root / "test_set.csv").write_text("box001\n")
    report = import_released(root, tmp_path / "data" / "sn8", val_share=0.5)
    assert report["splits"] == {"train": 1, "val": 1, "test": 1}
    export_released(tmp_path / "data" / "sn8", tmp_path / "out")
    lists = {s: (tmp_path / "out" / f"{s}_set.csv").read_text() for s in ("train", "val", "test")}
    assert lists == {"train": "box002\n", "val": "box000\n", "test": "box001\n"}
    with open(tmp_path / "out" / "test_set.csv") as f:  # the evaluator's read_test_shapes
        assert [row[0] for row in csv.reader(f, delimiter=",")] == ["box001"]


@pytest.mark.parametrize("line", ["../../../../etc/passwd.obj", "/etc/passwd", "a/b"])
def test_a_split_list_naming_a_path_is_refused_with_its_line(tmp_path: Path, line: str):
    """A split list holds shape ids; a path there (climbing out, absolute) is never read."""
    root = tmp_path / "rel"
    authors_urdf(root, "box000", box())
    authors_views(root, "box000", box())
    _annotations(root, "box000", np.random.default_rng(1))
    (root / "test_set.csv").write_text(f"box000\n{line}\n")
    with pytest.raises(ReleasedError, match=r"test_set\.csv:2: .* is not a shape id"):
        import_released(root, tmp_path / "data" / "sn8")
    assert not (tmp_path / "data" / "sn8").exists()


def test_a_urdf_mesh_linked_outside_the_release_is_refused(tmp_path: Path):
    """A mesh inside the release that is a link to a file outside it is not copied."""
    root = tmp_path / "rel"
    for shape in ("box000", "box001"):
        authors_urdf(root, shape, box())
        authors_views(root, shape, box())
        _annotations(root, shape, np.random.default_rng(1))
    secret = tmp_path / "secret.obj"
    box().export(secret)
    (root / "processed" / "box001.obj").unlink()
    (root / "processed" / "box001.obj").symlink_to(secret)
    (root / "test_set.csv").write_text("box000\nbox001\n")
    report = import_released(root, tmp_path / "data" / "sn8")
    assert [s["id"] for s in report["skipped"]] == ["box001"]
    assert "is outside the released folder" in report["skipped"][0]["reason"]
    assert not list((tmp_path / "data" / "sn8" / "urdf").glob("box001*"))


# ---------------------------------------------------------------------------- orientation


def get_orientation2(contact1: np.ndarray, cos: np.ndarray) -> np.ndarray:
    """L2G's getOrientation2 (l2g_core/utils/grasp_utils.py), step by step in torch float64:
    X = c1 - centre, negated unless X_z > 0, normalised; + 0.001 where |X_x X_y| <= 1e-6."""
    import torch
    import torch.nn.functional as F

    c1 = torch.from_numpy(contact1[:, 0])
    centre = torch.from_numpy((contact1[:, 0] + contact1[:, 1]) / 2)
    cos_t = torch.from_numpy(cos)
    x = c1 - centre
    x = x.where(x[:, 2].gt(0)[:, None].expand_as(x), torch.neg(x))
    x = F.normalize(x, dim=1)
    x = x.where(torch.abs(x[:, 0] * x[:, 1]).gt(1e-6)[:, None].expand_as(x), x + 0.001)
    x = F.normalize(x, dim=1)
    z_axis = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand_as(x)
    t_y = F.normalize(torch.cross(z_axis, x, dim=1), dim=1)
    t_z = torch.cross(x, t_y, dim=1)
    sin = torch.sqrt(1 - cos_t * cos_t)
    z = F.normalize(cos_t[:, None] * t_y + sin[:, None] * t_z, dim=1)
    y = F.normalize(torch.cross(z, x, dim=1), dim=1)
    return torch.stack([x, y, z], dim=1).transpose(-1, -2).numpy()


def generator_grasps(rng: np.random.Generator, n: int = 48) -> dict[str, np.ndarray]:
    """Grasps as GPNet's generator and get_contact_cos.py write them: a pose (centre, q,
    width) with X running from c1 to c2 (getContactPoint: c1 = centre - w/2 X), the cosine
    from q by getCosAngle (X flipped only where X_z < 0, GPNet's own guard on X_x), a third
    of them with an exactly horizontal X (the box and cylinder faces), of either x sign."""
    x = rng.normal(size=(n, 3))
    a = rng.uniform(0.2, 1.3, n // 3) * rng.choice([-1, 1], n // 3) + rng.choice([0, np.pi], n // 3)
    x[: n // 3] = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    up = np.where(x[:, 2:] < 0, -x, x)  # getCosAngle's X
    t_y = np.cross([0.0, 0.0, 1.0], up)
    t_y /= np.linalg.norm(t_y, axis=1, keepdims=True)
    pitch = rng.uniform(0.05, np.pi - 0.05, n)
    z = np.cos(pitch)[:, None] * t_y + np.sin(pitch)[:, None] * np.cross(up, t_y)
    rot = np.stack([x, np.cross(z, x), z], axis=-1)
    centres = rng.uniform(-0.02, 0.02, (n, 3)) + [0, 0, 0.03]
    widths = rng.uniform(0.02, 0.08, n)
    contacts = np.stack([centres - widths[:, None] / 2 * x, centres + widths[:, None] / 2 * x], 1)
    guard = np.abs(up[:, 0] * up[:, 1]) < 1e-6
    gx = np.where(guard[:, None], up + [0.001, 0, 0], up)
    ty = -np.cross(gx / np.linalg.norm(gx, axis=1, keepdims=True), [0.0, 0.0, 1.0])
    cos = np.clip(np.sum(z * ty / np.linalg.norm(ty, axis=1, keepdims=True), axis=1), -1, 1)
    success = rng.uniform(size=n) < 0.5
    return {"centres": centres, "q": matrix_to_quat_wxyz(rot), "widths": widths,
            "contacts": contacts, "cos": cos, "z": z, "success": success}  # fmt: skip


def write_candidates(root: Path, shape: str, g: dict, offset: bool, folder: str = "candidate"):
    """annotations/<folder>/<shape>_{c,q,d,contact,cos}.npy and simulateResult/<shape>.npy;
    _c with the simulator's +15 mm along Z (the generator's) or without (get_contact_cos)."""
    cand = root / "annotations" / folder
    cand.mkdir(parents=True, exist_ok=True)
    centres = g["centres"] + (0.015 * g["z"] if offset else 0.0)
    for suffix, array in (("c", centres), ("q", g["q"]), ("d", g["widths"]),
                          ("contact", g["contacts"]), ("cos", g["cos"])):  # fmt: skip
        np.save(cand / f"{shape}_{suffix}.npy", array)
    (root / "annotations" / "simulateResult").mkdir(parents=True, exist_ok=True)
    np.save(root / "annotations" / "simulateResult" / f"{shape}.npy", g["success"])


def test_authors_frame_is_get_orientation2_horizontal_axes_and_guard_included():
    rng = np.random.default_rng(3)
    contacts = rng.normal(size=(64, 2, 3))
    contacts[:16, 1, 2] = contacts[:16, 0, 2]  # exactly horizontal: X = c2 - c1
    contacts[16:24, 1, :2] = contacts[16:24, 0, :2]  # vertical: the guard
    contacts[24:28, 1, 1] = contacts[24:28, 0, 1]  # along x: the guard too
    cos = rng.uniform(-1, 1, 64)
    assert np.abs(authors_frame(contacts, cos) - get_orientation2(contacts, cos)).max() < 1e-12
    x = authors_frame(contacts[:16], cos[:16])[:, :, 0]
    towards_c2 = contacts[:16, 1] - contacts[:16, 0]
    assert (np.sum(x * towards_c2, axis=1) > 0).all()


def test_the_generators_grasps_import_as_their_released_poses(tmp_path: Path):
    """Point 2: the imported quaternions are getOrientation2 of the files' (c1, c2, cos)
    and equal the released _q up to the finger swap, the horizontal axes of either x sign
    included; the suite's own frame of what it stored is the same grasp."""
    root = tmp_path / "rel"
    g = generator_grasps(np.random.default_rng(4))
    authors_urdf(root, "box000", box())
    authors_views(root, "box000", box())
    write_candidates(root, "box000", g, offset=True)
    (root / "test_set.csv").write_text("box000\n")
    report = import_released(root, tmp_path / "data" / "sn8")
    assert report["q_check"]["shapes"] == 1 and report["q_check"]["grasps_over_tol"] == 0
    assert report["q_check"]["max_deg"] < 1e-4  # arccos near 1: ~1e-6 deg of noise
    got = read_npz(DataSet(tmp_path / "data" / "sn8").grasps("box000"))
    want = matrix_to_quat_wxyz(get_orientation2(g["contacts"], g["cos"]))
    assert np.abs(np.abs(np.sum(got["quats_wxyz"] * want, axis=1)) - 1).max() < 1e-12
    assert np.degrees(rotation_angle(got["quats_wxyz"], g["q"])).max() < 1e-4
    horizontal = slice(0, 16)
    assert (g["contacts"][horizontal, 0, 2] == g["contacts"][horizontal, 1, 2]).all()
    assert (g["contacts"][horizontal, 0, 0] > g["contacts"][horizontal, 1, 0]).any()
    _, suite_q, _ = contacts_to_pose(got["contacts"], got["cos"])
    assert np.degrees(rotation_angle(suite_q, g["q"])).max() < 1e-4
    assert np.allclose(got["centres"], g["centres"], atol=1e-12)
    assert np.allclose(got["widths"], g["widths"], atol=1e-12)


def test_the_export_writes_what_get_orientation2_reads_as_the_sets_poses(tmp_path: Path):
    """On export the contacts are ordered so that getOrientation2 of (c1, c2, cos) is the
    set's own pose (no finger swap), and _q is that pose, horizontal axes included."""
    root = tmp_path / "rel"
    g = generator_grasps(np.random.default_rng(5))
    authors_urdf(root, "box000", box())
    authors_views(root, "box000", box())
    write_candidates(root, "box000", g, offset=True)
    (root / "test_set.csv").write_text("box000\n")
    import_released(root, tmp_path / "data" / "sn8")
    ds = DataSet(tmp_path / "data" / "sn8")
    mine = read_npz(ds.grasps("box000"))
    canon = canonical_contacts(mine["contacts"])  # a suite set: canonical order and cos
    write_npz(ds.grasps("box000"), **{**mine, "contacts": canon,
              "quats_wxyz": contacts_to_pose(canon, mine["cos"])[1]})  # fmt: skip
    export_released(ds.root, tmp_path / "out")
    cand = tmp_path / "out" / "annotations" / "candidate"
    contacts, cos = np.load(cand / "box000_contact.npy"), np.load(cand / "box000_cos.npy")
    frame = get_orientation2(contacts, cos)
    suite = grasp_frame(canon, mine["cos"])
    assert np.abs(frame - suite).max() < 1e-9
    q = np.load(cand / "box000_q.npy")
    assert np.abs(np.abs(np.sum(q * matrix_to_quat_wxyz(frame), axis=1)) - 1).max() < 1e-12


# ------------------------------------------------------------------ corrected annotations


def test_gpnets_corrected_annotations_are_preferred_and_reported(tmp_path: Path):
    """Point 3: where annotations/candidate_contact_v2/ holds a shape's contacts and
    cosines (GPNet's training loader reads _c, _contact and _cos there, _q and _d from
    candidate/), they are read; candidate/ elsewhere. Each shape's choice is in the
    manifest and the counts in the report. The export writes both folders."""
    root = tmp_path / "rel"
    rng = np.random.default_rng(6)
    right, plain = generator_grasps(rng), generator_grasps(rng)
    wrong = {**right, "contacts": right["contacts"] + 0.015 * right["z"][:, None]}
    for shape, g in (("box000", wrong), ("box001", plain)):
        authors_urdf(root, shape, box())
        authors_views(root, shape, box())
        write_candidates(root, shape, g, offset=True)
    write_candidates(root, "box000", right, offset=False, folder="candidate_contact_v2")
    for suffix in ("q", "d"):  # GPNet's corrected folder has no _q or _d
        (root / "annotations" / "candidate_contact_v2" / f"box000_{suffix}.npy").unlink()
    (root / "test_set.csv").write_text("box000\nbox001\n")
    report = import_released(root, tmp_path / "data" / "sn8")
    assert report["annotations"] == {"candidate": 1, "candidate_contact_v2": 1}
    ds = DataSet(tmp_path / "data" / "sn8")
    assert {o["id"]: o["annotations"] for o in ds.objects()} == {
        "box000": "candidate_contact_v2", "box001": "candidate"
    }  # fmt: skip
    for shape, g in (("box000", right), ("box001", plain)):
        got = read_npz(ds.grasps(shape))
        assert np.array_equal(got["contacts"], g["contacts"]), shape
        assert np.degrees(rotation_angle(got["quats_wxyz"], g["q"])).max() < 1e-4
    export_released(ds.root, tmp_path / "out")
    for suffix in ("c", "contact", "cos"):
        a, b = (tmp_path / "out" / "annotations" / f / f"box000_{suffix}.npy"
                for f in ("candidate", "candidate_contact_v2"))  # fmt: skip
        assert a.read_bytes() == b.read_bytes()


# ------------------------------------------------------------------------ centre offset


def test_the_centre_convention_is_told_per_shape_from_the_data(tmp_path: Path):
    """Point 4: GPNet's generator writes _c with the simulator's +15 mm along Z, its
    get_contact_cos.py without; which one a shape follows is found from the data (with _q's
    Z, or the frame's where _q is absent) and reported; the export writes _c without it,
    as L2G's evaluator compares its un-offset predictions with _c as found."""
    root = tmp_path / "rel"
    rng = np.random.default_rng(7)
    cases = {"box000": True, "box001": False, "box002": True, "box003": None}
    grasps = {}
    for shape, offset in cases.items():
        authors_urdf(root, shape, box())
        authors_views(root, shape, box())
        grasps[shape] = g = generator_grasps(rng)
        write_candidates(root, shape, g, offset=bool(offset))
    (root / "annotations" / "candidate" / "box002_q.npy").unlink()  # Z from the frame
    wrong = grasps["box003"]["centres"] + [0.005, 0, 0]  # 5 mm off: neither
    np.save(root / "annotations" / "candidate" / "box003_c.npy", wrong)
    (root / "test_set.csv").write_text("".join(f"{s}\n" for s in cases))
    report = import_released(root, tmp_path / "data" / "sn8")
    assert report["centre_offset"] == {"15mm": 2, "none": 1, "neither": 1}
    assert report["centre_check_mm"] < 1e-6
    ds = DataSet(tmp_path / "data" / "sn8")
    assert {o["id"]: o["centre_offset"] for o in ds.objects()} == {
        "box000": "15mm", "box001": "none", "box002": "15mm", "box003": "neither"
    }  # fmt: skip
    for shape, g in grasps.items():  # the centres are the contacts' either way
        assert np.allclose(read_npz(ds.grasps(shape))["centres"], g["centres"], atol=1e-12)
    export_released(ds.root, tmp_path / "out")
    cand = tmp_path / "out" / "annotations" / "candidate"
    contacts = np.load(cand / "box000_contact.npy")
    assert np.abs(np.load(cand / "box000_c.npy") - contacts.mean(axis=1)).max() < 1e-12
    again = import_released(tmp_path / "out", tmp_path / "data" / "back")
    assert again["centre_offset"] == {"15mm": 0, "none": 4, "neither": 0}


# --------------------------------------------------------------------------- YCB clouds


def ycb_release(root: Path, rng: np.random.Generator, camera: bool = True) -> dict:
    """An L2G YCB-76-style folder: point_clouds/<id>/pc<v>.npy in the table frame with the
    table's points (z = 0, the back-projection's zeroed rays among them) and a 25 cm bottle
    standing above L2G's 22 cm crop; images/<id>/CameraInfo.npy; bare ids in test_set.csv
    (YCB76_Data reads each line whole); no annotations (YCB-76 is scored in simulation)."""
    bottle = trimesh.creation.cylinder(0.035, 0.25).apply_translation((0, 0, 0.125))
    authors_urdf(root, "bottle", bottle)
    images = root / "images" / "bottle"
    images.mkdir(parents=True)
    poses = look_at_poses(np.array([0.3, 2.0, 4.0]), np.radians([40.0, 60.0, 30.0]),
                          np.array([0.5, 0.55, 0.6]), np.array([0.0, 0.0, 0.1]))  # fmt: skip
    K = Intrinsics.from_fov(97, 61, 45.0).matrix
    if camera:
        info = np.zeros(len(poses), dtype=CAMERA_DTYPE)
        for v, pose in enumerate(poses):
            info[v] = (f"view{v}".encode(), pose[:3, 3], matrix_to_quat_wxyz(pose[:3, :3]),
                       K.reshape(9))  # fmt: skip
        np.save(images / "CameraInfo.npy", info)
    clouds = root / "point_clouds" / "bottle"
    clouds.mkdir(parents=True)
    pcs = []
    for v in range(len(poses)):
        surface = bottle.sample(400, seed=v)
        table = np.c_[rng.uniform(-0.2, 0.2, (200, 2)), np.zeros(200)]
        pcs.append(np.concatenate([surface, table, np.zeros((5, 3))]))
        np.save(clouds / f"pc{v}.npy", pcs[-1])
    (root / "test_set.csv").write_text("bottle\n")
    return {"clouds": pcs, "poses": poses, "K": K}


def test_ycb_clouds_are_read_and_fed_as_the_authors_loaders_do(tmp_path: Path):
    """Point 6: L2G's YCB loaders keep the table points (no 2 mm shelf); YCB76_Data does not
    crop (pc / [0.11, 0.11, 0.22] only), the ycb8_test split crops (prune_and_normalize)."""
    from l2g.data.dataset import clean_cloud, model_cloud, model_input, view_points
    from l2g.evaluation.evaluate import predict_set

    written = ycb_release(tmp_path / "YCB-76", np.random.default_rng(8))
    import_released(tmp_path / "YCB-76", tmp_path / "data" / "ycb76", test_only=True, crop=False)
    import_released(tmp_path / "YCB-76", tmp_path / "data" / "ycb8", test_only=True)
    whole, cropped = DataSet(tmp_path / "data" / "ycb76"), DataSet(tmp_path / "data" / "ycb8")
    assert whole.objects()[0]["model_input"] == {"shelf": False, "crop": False}
    assert cropped.objects()[0]["model_input"] == {"shelf": False, "crop": True}
    views, rule = read_npz(whole.views("bottle")), model_input(whole.objects()[0])
    scale = np.array([0.11, 0.11, 0.22])
    for v, pc in enumerate(written["clouds"]):
        assert np.array_equal(view_points(views, v), pc.astype(np.float32))
        fed = clean_cloud(
            view_points(views, v).astype(np.float64), **model_input(whole.objects()[0])
        )
        assert np.allclose(fed / scale, pc / scale, atol=1e-6)  # YCB76_Data: the whole cloud
        inside = (np.abs(pc[:, 0]) <= 0.11) & (np.abs(pc[:, 1]) <= 0.11) & (pc[:, 2] <= 0.22)
        pruned = clean_cloud(view_points(views, v).astype(np.float64), shelf=False, crop=True)
        assert np.allclose(pruned, pc[inside], atol=1e-6)  # ycb8_test: prune_and_normalize
        assert (pc[:, 2] > 0.22).any() and (pc[:, 2] <= 0.002).sum() >= 205
    rng = np.random.default_rng(0)
    cloud = model_cloud(view_points(views, 0), 4096, rng, **rule)
    assert cloud[:, 2].max() > 0.22 and (cloud[:, 2] == 0).any()

    class Recorder:  # a predictor that records the rule it is called with
        rules: list = []

        def __call__(self, points, rng, shelf=True, crop=True):
            self.rules.append((shelf, crop))
            return None

    out = predict_set(Recorder(), whole, whole.objects(), seed=0, warmup=0)
    assert Recorder.rules == [(False, False)] * 3 and len(out[0][3]) == len(written["clouds"][0])


# ----------------------------------------------------------------------------- round trip


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}  # fmt: skip


def test_an_imported_ycb_set_exports_and_round_trips_byte_for_byte(tmp_path: Path):
    """Point 8: an imported YCB set is exported (its clouds to point_clouds/, its
    CameraInfo read and written again, depth maps where the EXRs gave an image size), and
    export -> import -> export gives the same bytes; without a CameraInfo it exports too."""
    root = tmp_path / "YCB-8"
    written = ycb_release(root, np.random.default_rng(9))
    bottle = trimesh.creation.cylinder(0.035, 0.25).apply_translation((0, 0, 0.125))
    renderer, intr = Renderer(bottle, table=True), Intrinsics.from_fov(97, 61, 45.0)
    for v, pose in enumerate(written["poses"]):  # odd-sized half-float renders beside them
        depth = renderer.render(pose, intr)
        write_exr(root / "images" / "bottle" / f"render{v}Depth0001.exr",
                  np.where(depth > 0, depth, FAR), half=True)  # fmt: skip
    write_candidates(root, "bottle", generator_grasps(np.random.default_rng(10)), offset=True)
    import_released(root, tmp_path / "data" / "a", test_only=True)
    a = DataSet(tmp_path / "data" / "a")
    views = read_npz(a.views("bottle"))
    assert tuple(views["image_size"]) == (97, 61) and np.allclose(views["K"], intr.matrix)
    assert np.allclose(views["camera_poses"], written["poses"], atol=1e-9)
    export_released(a.root, tmp_path / "e1")
    import_released(tmp_path / "e1", tmp_path / "data" / "b", test_only=True)
    export_released(tmp_path / "data" / "b", tmp_path / "e2")
    first, second = _tree(tmp_path / "e1"), _tree(tmp_path / "e2")
    assert "point_clouds/bottle/pc2.npy" in first and "images/bottle/render2Depth0001.exr" in first
    assert first.keys() == second.keys() and first == second
    assert (first["images/bottle/CameraInfo.npy"] ==
            (root / "images" / "bottle" / "CameraInfo.npy").read_bytes())  # fmt: skip
    b = read_npz(DataSet(tmp_path / "data" / "b").views("bottle"))
    assert np.array_equal(b["points"], views["points"])

    bare = tmp_path / "YCB-76"
    ycb_release(bare, np.random.default_rng(11), camera=False)
    import_released(bare, tmp_path / "data" / "c", test_only=True, crop=False)
    export_released(tmp_path / "data" / "c", tmp_path / "e3")
    import_released(tmp_path / "e3", tmp_path / "data" / "d", test_only=True, crop=False)
    export_released(tmp_path / "data" / "d", tmp_path / "e4")
    assert not (tmp_path / "e3" / "images").exists()
    assert _tree(tmp_path / "e3") == _tree(tmp_path / "e4")


# ------------------------------------------------------------------- depth as the loader


def authors_cloud(exr: Path, position, orientation, K) -> np.ndarray:
    """L2G's get_point_cloud_from_cam_info: exr2tiff (R as float32), cv2.resize to 224 x 224
    INTER_NEAREST, Depth2PointCloud (its float32 QuaternionToMatrix), NaN and > 100 m to 0,
    then the points above the 2 mm shelf."""
    cv2 = pytest.importorskip("cv2")
    with OpenEXR.File(str(exr), separate_channels=True) as f:
        depth = np.asarray(f.channels()["R"].pixels, dtype=np.float32)
    org_h, org_w = depth.shape
    depth = cv2.resize(depth, (224, 224), interpolation=cv2.INTER_NEAREST)
    h, w = depth.shape
    cx, cy, fx, fy = K[0, 2] * w / org_w, K[1, 2] * h / org_h, K[0, 0], K[1, 1]
    x, y = np.meshgrid(np.arange(w), np.arange(h))
    x3 = (x - cx) * depth * 1.0 / fx * org_w / w
    y3 = (y - cy) * depth * 1.0 / fy * org_h / h
    pc = np.stack([x3.ravel(), -y3.ravel(), -depth.ravel()], axis=0)
    mat = np.zeros((4, 4), dtype=np.float32)
    mat[:3, :3] = rotation(np.asarray(orientation) / np.linalg.norm(orientation))
    mat[:3, 3], mat[3, 3] = position, 1
    with np.errstate(invalid="ignore"):
        pc = (mat @ np.concatenate([pc, np.ones((1, pc.shape[1]))], 0))[:3].T
        pc[(pc != pc) | (np.abs(pc) > 100)] = 0.0
    return pc[pc[:, 2] > 0.002]


@pytest.mark.parametrize(("size", "half"), [((97, 61), True), ((800, 600), False)])
def test_half_and_float_depth_of_odd_sizes_give_the_authors_clouds(tmp_path: Path, size, half):
    """The depth maps as Blender wrote them for GPNet (half or float EXR, any size) give the
    cloud of L2G's loader on the same files, to float32 precision."""
    from l2g.data.dataset import view_points

    root = tmp_path / "rel"
    authors_urdf(root, "box000", box())
    authors_views(root, "box000", box(), size=size, half=half)
    _annotations(root, "box000", np.random.default_rng(12))
    (root / "test_set.csv").write_text("box000\n")
    import_released(root, tmp_path / "data" / "sn8")
    views = read_npz(DataSet(tmp_path / "data" / "sn8").views("box000"))
    info = np.load(root / "images" / "box000" / "CameraInfo.npy")
    for v, item in enumerate(info):
        exr = root / "images" / "box000" / f"render{v}Depth0001.exr"
        K = item["calibration_matrix"].reshape(3, 3)
        want = authors_cloud(exr, item["position"], item["orientation"], K)
        got = view_points(views, v)
        assert got.shape == want.shape and len(want) > 100
        assert np.abs(got - want).max() < 1e-6


CANDIDATE_RATE = """
import sys
import numpy as np
from l2g.data.dataset import DataSet, read_npz, view_points
from l2g.device import denormals_flushed
from l2g.evaluation.evaluate import random_candidate_rate
ds = DataSet(__import__("pathlib").Path(sys.argv[1]))
view = view_points(read_npz(ds.views("bottle")), 0).astype(np.float64)
with denormals_flushed():  # as the evaluate stage runs
    print(random_candidate_rate(view, read_npz(ds.grasps("bottle")), 0.0035))
"""


def test_a_view_with_its_table_is_scored_with_denormals_flushed(tmp_path: Path):
    """A YCB view keeps its table at z = 0, on which scipy's cKDTree build segfaulted with
    the evaluate stage's denormal flushing on (l2g.device.denormals_kept lifts it there)."""
    import subprocess
    import sys

    root = tmp_path / "YCB"
    ycb_release(root, np.random.default_rng(0))
    write_candidates(root, "bottle", generator_grasps(np.random.default_rng(1)), offset=True)
    import_released(root, tmp_path / "data" / "external", test_only=True, crop=False)
    folder = str(tmp_path / "data" / "external")
    out = subprocess.run([sys.executable, "-c", CANDIDATE_RATE, folder],
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
