"""The released benchmark's layout (GPNet's ShapeNetSem-8, L2G's YCB-8 / YCB-76) read into
the suite's data set format, and a set of the suite written in it (REFERENCE.md, "Released
layout").

The layout, per shape id:
  <split>_set.csv                      one id per line (train, test, train_half, ...): bare
                                       in GPNet's lists, read whole by the evaluator;
                                       "<id>.obj" in others, read to the first '.'
  images/<id>/CameraInfo.npy           structured: id b"view<v>", position (3,), orientation
                                       (4,) wxyz, calibration_matrix (9,), camera to world
  images/<id>/render<v>Depth0001.exr   depth in the R channel; no return: a huge depth
  point_clouds/<id>/pc<v>.npy          YCB sets: the view's cloud itself, table frame, its
                                       table points kept (as L2G's YCB loaders keep them)
  annotations/candidate/<id>_contact.npy (N, 2, 3), _cos.npy (N,), _c.npy (N, 3) centres
                                       with the simulator's +15 mm along the gripper's Z
                                       (GPNet's generator) or without (get_contact_cos.py):
                                       told per shape from the data, written without,
                                       _q.npy (N, 4) wxyz, _d.npy (N,) widths
  annotations/candidate_contact_v2/    GPNet's corrected _contact, _cos and _c: preferred
  annotations/simulateResult/<id>.npy  (N,) bool
  urdf/<id>.urdf                       with the meshes it names, relative to urdf/ (GPNet:
                                       ../processed/<id>.obj; an empty first line)

Depth is back-projected as the authors' loader does (dataset/sample_grasp_dataset.py and
depth2points.py of antoalli/L2G): the depth map resized to 224 x 224 by nearest neighbour
(OpenCV's INTER_NEAREST: source pixel floor(x (1 / (224 / W)))), the intrinsics scaled,
pixel (x, y, d) -> ((x - cx) d / fx, -(y - cy) d / fy, -d), through the camera pose to the
world; NaN coordinates and those beyond 100 m set to 0; points at or below 2 mm dropped
(the table). `resolution=0` keeps the depth map's own size (the round trip of a set
exported here is then lossless to float32 precision).

A grasp is (contacts, cos) in both formats, its orientation L2G's getOrientation2 of them,
and the released _q compared with it (l2g/data/released_grasps.py). The release has
no validation split: `val_share` of each training list (every k-th id) becomes one. An
imported views file also holds camera_wxyz (V, 4), the CameraInfo orientations as read,
which the export writes back (so export -> import -> export keeps the bytes).
"""

from __future__ import annotations

import re
import shutil
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from l2g.data.dataset import DataSet, read_npz, view_points
from l2g.data.released_grasps import (
    CORRECTED,
    Q_TOL_DEG,
    ReleasedError,
    read_grasps,
    write_grasps,
)
from l2g.grasp import matrix_to_quat_wxyz, quat_wxyz_to_matrix
from l2g.io import atomic_path, write_npz

AUTHORS_SIZE = 224  # the authors' loader resizes every depth map to 224 x 224
FAR = 1.0e10  # depth written where a ray hits nothing (> 100 m: the loader zeroes it)
SHELF = 0.002  # m: the loader keeps points above this height
CAMERA_DTYPE = np.dtype(
    [
        ("id", "S16"),
        ("position", "<f8", (3,)),
        ("orientation", "<f8", (4,)),
        ("calibration_matrix", "<f8", (9,)),
    ]  # fmt: skip
)
VIEW = re.compile(rb"view(\d+)")


# ------------------------------------------------------------------------ depth and views


def read_exr_depth(path: Path) -> np.ndarray:
    """(H, W) float32 depth from the R channel of an OpenEXR file (the authors' exr2tiff)."""
    import OpenEXR

    try:
        with OpenEXR.File(str(path), separate_channels=True) as exr:
            channels = exr.channels()
            name = "R" if "R" in channels else next(iter(channels))
            return np.asarray(channels[name].pixels, dtype=np.float32)
    except Exception as err:  # OpenEXR raises RuntimeError and others for a bad file
        raise ReleasedError(f"{path}: not a readable OpenEXR depth map ({err})") from None


def write_exr_depth(path: Path, depth: np.ndarray) -> None:
    """(H, W) depth as float32 R, G and B channels (as the released renders), atomically."""
    import OpenEXR

    d = np.ascontiguousarray(depth, dtype=np.float32)
    channels = {c: OpenEXR.Channel(d) for c in "RGB"}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path, ".exr") as tmp, OpenEXR.File(header, channels) as exr:
        exr.write(str(tmp))


def nearest_resize(depth: np.ndarray, size: int) -> np.ndarray:
    """OpenCV's INTER_NEAREST to (size, size), as cv2.resize computes it: destination pixel x
    takes source column min(floor(x * (1 / (size / W))), W - 1) in double precision, and the
    same for rows. floor(x * (W / size)) differs from it for 123 of the sides 16..2048, 800
    among them (at 7 of its 224 columns)."""
    h, w = depth.shape
    x = np.arange(size, dtype=np.float64)
    cols = np.minimum(np.floor(x * (1.0 / (size / w))).astype(np.int64), w - 1)
    rows = np.minimum(np.floor(x * (1.0 / (size / h))).astype(np.int64), h - 1)
    return depth[np.ix_(rows, cols)]


def pose_matrix(position: np.ndarray, orientation_wxyz: np.ndarray) -> np.ndarray:
    """(4, 4) camera to world from a position and a wxyz quaternion (normalised first)."""
    q = np.asarray(orientation_wxyz, dtype=np.float64)
    pose = np.eye(4)
    pose[:3, :3] = quat_wxyz_to_matrix(q / np.linalg.norm(q))
    pose[:3, 3] = position
    return pose


def back_project(
    depth: np.ndarray, K: np.ndarray, pose: np.ndarray, resolution: int = AUTHORS_SIZE
) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """The authors' cloud of one depth map: (points (P, 3) world frame above the shelf,
    the intrinsics at the resolution used, (width, height)). resolution 0: the map's own."""
    org_h, org_w = depth.shape
    if resolution:
        depth = nearest_resize(depth, resolution)
    h, w = depth.shape
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    fx, fy = K[0, 0] * w / org_w, K[1, 1] * h / org_h  # the loader's x org_w / width
    cx, cy = K[0, 2] * w / org_w, K[1, 2] * h / org_h
    x, y = np.meshgrid(np.arange(w), np.arange(h))
    d = depth.astype(np.float64)
    camera = np.stack([(x - cx) * d / fx, -((y - cy) * d / fy), -d], axis=-1).reshape(-1, 3)
    with np.errstate(invalid="ignore"):
        world = camera @ pose[:3, :3].T + pose[:3, 3]
        world[~np.isfinite(world) | (np.abs(world) > 100.0)] = 0.0
    scaled = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return world[world[:, 2] > SHELF], scaled, (w, h)


def read_camera_info(path: Path) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """view index -> (camera-to-world pose (4, 4), K (3, 3), the orientation as written
    (4,) wxyz) from a CameraInfo.npy."""
    try:
        info = np.load(path, allow_pickle=False)
        names = set(info.dtype.names or ())
    except Exception as err:
        raise ReleasedError(f"{path}: not a CameraInfo array ({err})") from None
    if not {"id", "position", "orientation", "calibration_matrix"} <= names:
        raise ReleasedError(
            f"{path}: expected the fields id, position, orientation, calibration_matrix"
        )
    out = {}
    for item in info:
        match = VIEW.fullmatch(bytes(item["id"]).rstrip(b"\0"))
        if not match:
            raise ReleasedError(f"{path}: camera id {item['id']!r} is not view<v>")
        pose = pose_matrix(item["position"], item["orientation"])
        K = np.asarray(item["calibration_matrix"], float).reshape(3, 3)
        out[int(match[1])] = (pose, K, np.asarray(item["orientation"], dtype=np.float64))
    return out


def camera_info(poses: np.ndarray, K: np.ndarray, wxyz: np.ndarray | None = None) -> np.ndarray:
    """The CameraInfo array of a view file's poses (V, 4, 4) and K (3, 3); wxyz (V, 4): the
    orientations to write (an imported set's, as read, so a round trip keeps the bytes)."""
    if wxyz is None:
        wxyz = matrix_to_quat_wxyz(poses[:, :3, :3])
    info = np.zeros(len(poses), dtype=CAMERA_DTYPE)
    for v, pose in enumerate(poses):
        info[v] = (f"view{v}".encode(), pose[:3, 3], wxyz[v], np.asarray(K, float).reshape(9))
    return info


def exr_size(path: Path) -> tuple[int, int]:
    """(width, height) of an OpenEXR file's data window."""
    return tuple(int(n) for n in read_exr_depth(path).shape[::-1])  # type: ignore[return-value]


def depth_map(
    points: np.ndarray, pose: np.ndarray, K: np.ndarray, size: Sequence[int]
) -> np.ndarray:
    """(H, W) float32 z-depth of a view's points, each at the pixel it was cast through (the
    renderer's rays go through integer pixels); FAR where no point lies."""
    w, h = int(size[0]), int(size[1])
    camera = (points.astype(np.float64) - pose[:3, 3]) @ pose[:3, :3]
    d = -camera[:, 2]
    cols = np.rint(camera[:, 0] * K[0, 0] / d + K[0, 2]).astype(int)
    rows = np.rint(-camera[:, 1] * K[1, 1] / d + K[1, 2]).astype(int)
    inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h) & (d > 0)
    depth = np.full((h, w), FAR, dtype=np.float32)
    order = np.argsort(-d[inside])  # the nearer point wins a shared pixel
    depth[rows[inside][order], cols[inside][order]] = d[inside][order]
    return depth


# ----------------------------------------------------------------------------- import


SHAPE_ID = re.compile(r"[A-Za-z0-9_-]+")  # the ids the releases list (GPNet's hashes, YCB names)


def _split_lists(root: Path) -> dict[str, str]:
    """id -> split from the <split>_set.csv files (train and test; val if written here):
    bare ids or "<id>.<ext>", read to the first '.' as the authors' loaders do."""
    splits: dict[str, str] = {}
    for name in ("train", "val", "test"):
        path = root / f"{name}_set.csv"
        if not path.is_file():
            continue
        for number, line in enumerate(path.read_text().splitlines(), 1):
            shape = line.strip().split(".")[0]
            if line.strip() and not SHAPE_ID.fullmatch(shape):
                raise ReleasedError(
                    f"{path}:{number}: {line.strip()!r} is not a shape id (letters, digits, "
                    "'_' and '-', optionally .<ext>): a path is never read from a split list"
                )
            if shape:
                splits[shape] = name
    if not splits:
        raise ReleasedError(f"{root}: no train_set.csv or test_set.csv listing the shapes")
    return splits


def read_urdf(path: Path) -> ET.ElementTree:
    """A URDF parsed as pybullet reads it: whitespace before the XML declaration skipped
    (every URDF GPNet and its simulator ship begins with an empty line)."""
    try:
        return ET.ElementTree(ET.fromstring(path.read_bytes().lstrip()))
    except (ET.ParseError, OSError) as err:
        raise ReleasedError(f"{path}: not a URDF ({err})") from None


def urdf_meshes(tree: ET.ElementTree) -> list[ET.Element]:
    """The URDF's <mesh> elements, visual ones first, then collision."""
    return [m for tag in ("visual", "collision") for n in tree.iter(tag) for m in n.iter("mesh")]


def _copy_urdf(src: Path, release: Path, dest_root: Path, shape: str) -> Path:
    """urdf/<shape>.urdf of the release and every mesh it names into the set: each mesh
    (relative to urdf/ as pybullet resolves it, e.g. GPNet's ../processed/<id>.obj) must stay
    inside the released folder; its copy is urdf/<shape>/mesh<i><suffix>, the URDF rewritten
    to it. Returns the first mesh's copy (visual before collision)."""
    tree = read_urdf(src)
    meshes = urdf_meshes(tree)
    if not meshes:
        raise ReleasedError(f"{src}: names no mesh")
    root = release.resolve()
    names = list(dict.fromkeys(m.get("filename", "") for m in meshes))
    sources = [(src.parent / name).resolve() for name in names]  # links followed
    for name, source in zip(names, sources, strict=True):
        if Path(name).is_absolute() or not source.is_relative_to(root):
            raise ReleasedError(f"{src}: mesh {name!r} is outside the released folder {release}")
        if not source.is_file():
            raise ReleasedError(f"{src}: mesh {name!r} is not a file ({source})")
    folder = dest_root / "urdf"
    copies = {name: f"{shape}/mesh{i}{source.suffix}" for i, (name, source) in
              enumerate(zip(names, sources, strict=True))}  # fmt: skip
    (folder / shape).mkdir(parents=True, exist_ok=True)
    for name, source in zip(names, sources, strict=True):
        shutil.copyfile(source, folder / copies[name])
    for mesh in meshes:
        mesh.set("filename", copies[mesh.get("filename", "")])
    with atomic_path(folder / f"{shape}.urdf", ".urdf") as tmp:
        tree.write(tmp, xml_declaration=True, encoding="utf-8")
    return folder / copies[names[0]]


def _views(root: Path, shape: str, resolution: int) -> dict[str, np.ndarray]:
    """The views file of one shape: rendered depth maps back-projected (the table's 2 mm
    dropped, as L2G's get_point_cloud_from_cam_info), or YCB's clouds as they are (L2G's
    ycb8_test split and YCB76_Data read pc<v>.npy with no shelf filter), with their
    CameraInfo where the folder has one (the image size then from the EXRs, if any)."""
    images, pc_dir = root / "images" / shape, root / "point_clouds" / shape
    info_path = images / "CameraInfo.npy"
    cameras = read_camera_info(info_path) if info_path.is_file() else None
    clouds, poses, K, size = [], [], np.eye(3), (0, 0)
    if pc_dir.is_dir():  # YCB: the clouds themselves
        paths = sorted(pc_dir.glob("pc*.npy"), key=lambda p: int(p.stem[2:] or 0))
        for v, path in enumerate(paths):
            pc = _load_cloud(path)
            clouds.append(pc)  # the table kept, as L2G's YCB loaders keep it
            if cameras is None:
                poses.append(np.eye(4))
            elif v not in cameras:
                raise ReleasedError(f"{info_path}: no view{v} for {path.name}")
            else:
                poses.append(cameras[v][0])
                K = cameras[v][1]
                exr = images / f"render{v}Depth0001.exr"
                size = exr_size(exr) if exr.is_file() else size
    else:
        if cameras is None:
            raise ReleasedError(f"{info_path}: missing (nor point_clouds/{shape}/)")
        for v in sorted(cameras):
            pose, K_raw, _ = cameras[v]
            exr = images / f"render{v}Depth0001.exr"
            if not exr.is_file():
                raise ReleasedError(f"{exr}: missing (CameraInfo names view{v})")
            points, K, size = back_project(read_exr_depth(exr), K_raw, pose, resolution)
            clouds.append(points)
            poses.append(pose)
    if not clouds:
        raise ReleasedError(f"{root}: no view of {shape}")
    offsets = np.zeros(len(clouds) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(c) for c in clouds])
    out = {
        "points": np.concatenate(clouds).astype(np.float32),
        "offsets": offsets,
        "camera_poses": np.stack(poses),
        "K": K,
        "image_size": np.array(size, dtype=np.int64),
    }
    if cameras is not None:  # the orientations as written, for a byte-stable export
        out["camera_wxyz"] = np.stack([cameras[v][2] for v in range(len(clouds))])
    return out


def _load_cloud(path: Path) -> np.ndarray:
    try:
        pc = np.load(path, allow_pickle=False)
    except Exception as err:
        raise ReleasedError(f"{path}: not a numpy array ({err})") from None
    if pc.ndim != 2 or pc.shape[1] != 3 or not np.isfinite(pc).all():
        raise ReleasedError(f"{path}: expected a finite (P, 3) cloud")
    return pc


def _model_input(clouds: Path, crop: bool) -> dict[str, Any]:
    """The manifest's `model_input` of a shape where it is not the default (the table's
    2 mm dropped, then the crop; l2g.data.dataset.clean_cloud): a YCB cloud keeps its table
    points, and a set imported with crop=False is fed whole."""
    rule = {"shelf": not clouds.is_dir(), "crop": crop}
    return {} if all(rule.values()) else {"model_input": rule}


def import_released(
    path: Path,
    root: Path,
    resolution: int = AUTHORS_SIZE,
    val_share: float = 0.1,
    test_only: bool = False,
    crop: bool = True,
) -> dict[str, Any]:
    """The released folder `path` as the suite's set at `root` (manifest, views, grasps,
    URDFs, meshes). `test_only`: every listed shape is a test object (a set only tested on,
    as YCB-76). `crop`: the model input is cropped to L2G's workspace; False: the cloud is
    fed whole, as L2G's YCB76_Data does (dataset/sample_grasp_dataset.py). A YCB shape's
    table points are kept in the model input too (`model_input` in the manifest). A shape
    that cannot be read is skipped with its reason; returns the report."""
    path, ds = Path(path), DataSet(Path(root))
    if not path.is_dir():
        raise ReleasedError(f"{path}: not a folder")
    splits = _split_lists(path)
    if test_only:
        splits = dict.fromkeys(splits, "test")
    train = sorted(s for s, split in splits.items() if split == "train")
    if val_share > 0 and train and not any(split == "val" for split in splits.values()):
        step = max(2, round(1 / val_share))
        for shape in train[::step]:
            splits[shape] = "val"
    objects, skipped, offset_errors, q_checks = [], [], [], {}
    for shape in sorted(splits):
        try:
            urdf = path / "urdf" / f"{shape}.urdf"
            if not urdf.is_file():
                raise ReleasedError(f"{urdf}: missing")
            views = _views(path, shape, resolution)
            grasps, checks = read_grasps(path, shape, optional=test_only)
            mesh = _copy_urdf(urdf, path, ds.root, shape)
        except ReleasedError as err:
            skipped.append({"id": shape, "source": shape, "reason": str(err)})
            continue
        write_npz(ds.views(shape), **views)
        write_npz(ds.grasps(shape), **grasps)
        if mesh.suffix == ".obj":
            ds.mesh(shape).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(mesh, ds.mesh(shape))
        offset_errors.append(checks["centre_error"])
        if checks["q_check"] is not None:
            q_checks[shape] = checks["q_check"]
        objects.append({
            "id": shape, "category": "released", "split": splits[shape], "source": str(path),
            "files": {"mesh": f"meshes/{shape}.obj", "urdf": f"urdf/{shape}.urdf"},
            "views": int(len(views["offsets"]) - 1), "candidates": int(len(grasps["success"])),
            **({"annotations": checks["folder"]} if checks["folder"] else {}),
            **({"centre_offset": checks["centre_offset"]} if checks["centre_offset"] else {}),
            **({} if len(grasps["success"]) else {"annotated": False}),  # rule metrics: none
            **_model_input(path / "point_clouds" / shape, crop),
            **({"views_from": "point_clouds"} if (path / "point_clouds" / shape).is_dir() else {}),
        })  # fmt: skip
    if not objects:
        raise ReleasedError(f"{path}: no shape could be read ({len(skipped)} skipped)")
    (ds.root / "meshes").mkdir(parents=True, exist_ok=True)  # empty where no mesh is an .obj
    config = {
        "source": str(path.resolve()), "resolution": resolution, "val_share": val_share,
        "test_only": test_only, "crop": crop,
    }  # fmt: skip
    ds.write_manifest({
        "set": ds.name, "kind": "released", "config": config, "objects": objects,
        "skipped": skipped,
    })  # fmt: skip
    finite = [e for e in offset_errors if np.isfinite(e)]
    return {
        "set": ds.name,
        "objects": len(objects),
        "splits": {s: sum(o["split"] == s for o in objects) for s in ("train", "val", "test")},
        "skipped": skipped,
        "centre_check_mm": 1000.0 * max(finite) if finite else None,
        "annotations": {
            f: sum(o.get("annotations") == f for o in objects) for f in ("candidate", CORRECTED)
        },
        "centre_offset": {
            c: sum(o.get("centre_offset") == c for o in objects)
            for c in ("15mm", "none", "neither")
        },
        "q_check": {
            "shapes": len(q_checks),
            "max_deg": max((c[0] for c in q_checks.values()), default=None),
            "grasps_over_tol": sum(c[1] for c in q_checks.values()),
            "tol_deg": Q_TOL_DEG,
            "per_shape_max_deg": {k: round(c[0], 6) for k, c in sorted(q_checks.items())},
        },
    }


# ----------------------------------------------------------------------------- export


def export_released(root: Path, path: Path) -> dict[str, Any]:
    """The suite's set at `root` written in the released layout under `path`: depth maps
    from its views (each point at its pixel), CameraInfo, candidates (centres without the
    15 mm offset, as the authors' evaluator reads them), labels, URDFs with their meshes,
    the split lists (val as val_set.csv)."""
    ds, path = DataSet(Path(root)), Path(path)
    objects = ds.objects()
    lists: dict[str, list[str]] = {"train": [], "val": [], "test": []}
    for obj in objects:
        shape = obj["id"]
        if "." in shape:
            raise ReleasedError(f"{ds.root}: object id {shape!r} has a '.', which the lists cut")
        _export_views(ds, obj, path)
        g = read_npz(ds.grasps(shape), ("contacts", "cos", "success"))
        write_grasps(path, shape, g)
        _export_urdf(ds, shape, path / "urdf")
        lists[obj["split"]].append(shape)  # bare ids, as GPNet's lists and the evaluator
    for split, shapes in lists.items():
        if shapes:
            with atomic_path(path / f"{split}_set.csv", ".csv") as tmp:
                tmp.write_text("".join(f"{s}\n" for s in shapes))
    return {"set": ds.name, "objects": len(objects), "path": str(path),
            "splits": {s: len(v) for s, v in lists.items()}}  # fmt: skip


def _export_views(ds: DataSet, obj: dict[str, Any], path: Path) -> None:
    """One object's views in the layout: a set read from point_clouds/ (YCB) as its clouds
    again, with CameraInfo where it had one; every other set as CameraInfo and depth maps.
    Depth maps only where the image size is known (a YCB folder without EXRs has none)."""
    shape = obj["id"]
    views = read_npz(ds.views(shape), ("points", "offsets", "camera_poses", "K", "image_size"))
    clouds = obj.get("views_from") == "point_clouds"
    n = len(views["offsets"]) - 1
    if clouds:
        for v in range(n):
            _save_npy(path / "point_clouds" / shape / f"pc{v}.npy", view_points(views, v))
    if clouds and "camera_wxyz" not in views:
        return  # no camera was released: none to write
    folder = path / "images" / shape
    folder.mkdir(parents=True, exist_ok=True)
    if int(np.prod(views["image_size"])) > 0:
        for v, pose in enumerate(views["camera_poses"]):
            depth = depth_map(view_points(views, v), pose, views["K"], views["image_size"])
            write_exr_depth(folder / f"render{v}Depth0001.exr", depth)
    info = camera_info(views["camera_poses"], views["K"], views.get("camera_wxyz"))
    _save_npy(folder / "CameraInfo.npy", info)


def _save_npy(path: Path, array: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, ".npy") as tmp:
        np.save(tmp, array)


def _export_urdf(ds: DataSet, shape: str, folder: Path) -> None:
    """The object's URDF into folder/<shape>.urdf, its meshes beside it as
    folder/<shape>/mesh<i><suffix> (the import's names, so a round trip keeps them)."""
    src = ds.urdf(shape)
    tree = read_urdf(src)
    meshes = urdf_meshes(tree)
    names = list(dict.fromkeys(m.get("filename", "") for m in meshes))
    (folder / shape).mkdir(parents=True, exist_ok=True)
    copies = {}
    for i, name in enumerate(names):
        source = src.parent / name
        copies[name] = f"{shape}/mesh{i}{source.suffix}"
        shutil.copyfile(source, folder / copies[name])
    for mesh in meshes:
        mesh.set("filename", copies[mesh.get("filename", "")])
    with atomic_path(folder / f"{shape}.urdf", ".urdf") as tmp:
        tree.write(tmp, xml_declaration=True, encoding="utf-8")
