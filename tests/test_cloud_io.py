"""Reading user point clouds (l2g.data.cloud_io) and finding the table frame of a camera cloud."""

from __future__ import annotations

import re
from contextlib import AbstractContextManager
from pathlib import Path

import numpy as np
import pytest
import trimesh

from l2g.data.cloud_io import (
    SUFFIXES,
    CloudError,
    check_cloud,
    read_cloud,
    table_frame_from_camera,
    transform_points,
)


@pytest.fixture
def points() -> np.ndarray:
    """(50, 3) random points in metres, exactly representable in float32."""
    rng = np.random.default_rng(1)
    return rng.uniform(-0.5, 0.5, size=(50, 3)).astype(np.float32).astype(np.float64)


def raises_naming(path: Path | str, *words: str) -> AbstractContextManager:
    """pytest.raises(CloudError) whose message names `path` and contains every word."""
    pattern = "".join(f"(?=.*{re.escape(w)})" for w in (str(path), *words))
    return pytest.raises(CloudError, match=re.compile(pattern, re.DOTALL))


def write_pcd(path: Path, points: np.ndarray, data: str) -> None:
    """A PCD file with fields rgb (U4), x y z (F8), normal (F4, COUNT 3), DATA `data`."""
    n = len(points)
    rgb = np.arange(n, dtype=np.uint32) * 1000
    normal = np.tile(np.float32([0.0, 0.0, 1.0]), (n, 1))
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\n"
        "VERSION 0.7\nFIELDS rgb x y z normal\nSIZE 4 8 8 8 4\nTYPE U F F F F\n"
        f"COUNT 1 1 1 1 3\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n"
        f"DATA {data}\n"
    )
    if data == "ascii":
        rows = [
            f"{c} {x:.17g} {y:.17g} {z:.17g} {a} {b} {d}"
            for c, (x, y, z), (a, b, d) in zip(rgb, points, normal, strict=True)
        ]
        path.write_text(header + "\n".join(rows) + "\n")
        return
    row = np.dtype([("rgb", "<u4"), ("xyz", "<f8", (3,)), ("normal", "<f4", (3,))])
    table = np.zeros(n, dtype=row)
    table["rgb"], table["xyz"], table["normal"] = rgb, points, normal
    path.write_bytes(header.encode() + table.tobytes())


# ---- reading each format ------------------------------------------------------------------


@pytest.mark.parametrize("encoding", ["ascii", "binary"])
def test_ply_from_trimesh(tmp_path: Path, points: np.ndarray, encoding: str) -> None:
    path = tmp_path / f"cloud_{encoding}.ply"
    path.write_bytes(trimesh.PointCloud(points).export(file_type="ply", encoding=encoding))
    np.testing.assert_allclose(read_cloud(path), points, atol=1e-7)


@pytest.mark.parametrize("encoding", ["ascii", "binary"])
def test_ply_mesh_vertices(tmp_path: Path, encoding: str) -> None:
    mesh = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    path = tmp_path / "box.ply"
    path.write_bytes(mesh.export(file_type="ply", encoding=encoding))
    np.testing.assert_allclose(read_cloud(path), mesh.vertices, atol=1e-7)


def test_ply_hand_written_headers(tmp_path: Path, points: np.ndarray) -> None:
    """Properties in another order, other types, CRLF lines, big-endian binary."""
    props = "property uchar red\nproperty double z\nproperty double x\nproperty double y\n"
    header = f"ply\r\nformat {{}} 1.0\r\ncomment made by hand\r\nelement vertex 50\r\n{props}"
    ascii_path = tmp_path / "hand_ascii.PLY"
    rows = "\n".join(f"7 {z:.17g} {x:.17g}\t{y:.17g}" for x, y, z in points)
    ascii_path.write_text(header.format("ascii") + "end_header\n" + rows + "\n")
    np.testing.assert_array_equal(read_cloud(ascii_path), points)

    row = np.dtype([("red", "u1"), ("z", ">f8"), ("x", ">f8"), ("y", ">f8")])
    table = np.zeros(len(points), dtype=row)
    table["x"], table["y"], table["z"] = points.T
    big_path = tmp_path / "hand_big.ply"
    big_path.write_bytes(
        (header.format("binary_big_endian") + "end_header\n").encode() + table.tobytes()
    )
    np.testing.assert_array_equal(read_cloud(big_path), points)


@pytest.mark.parametrize("data", ["ascii", "binary"])
def test_pcd_round_trip(tmp_path: Path, points: np.ndarray, data: str) -> None:
    path = tmp_path / f"cloud_{data}.pcd"
    write_pcd(path, points, data)
    np.testing.assert_array_equal(read_cloud(path), points)


def test_npy_round_trip(tmp_path: Path, points: np.ndarray) -> None:
    np.save(tmp_path / "cloud.npy", points.astype(np.float32))
    np.testing.assert_array_equal(read_cloud(tmp_path / "cloud.npy"), points)
    np.save(tmp_path / "ints.npy", np.arange(12).reshape(4, 3))
    got = read_cloud(str(tmp_path / "ints.npy"))
    assert got.dtype == np.float64 and got.shape == (4, 3)


def test_xyz_round_trip(tmp_path: Path, points: np.ndarray) -> None:
    path = tmp_path / "cloud.xyz"
    rows = [f"{x:.17g}, {y:.17g},{z:.17g}, 0.5, 1" for x, y, z in points]
    path.write_text("# x y z nx ny\n\n" + "\n".join(rows[:25]) + "\n\n" + "\n".join(rows[25:]))
    np.testing.assert_array_equal(read_cloud(path), points)
    spaced = tmp_path / "spaced.xyz"
    spaced.write_text("\n".join(f"  {x:.17g}\t{y:.17g}  {z:.17g}" for x, y, z in points))
    np.testing.assert_array_equal(read_cloud(spaced), points)


# ---- errors -------------------------------------------------------------------------------


def test_unknown_suffix(tmp_path: Path) -> None:
    path = tmp_path / "cloud.obj"
    path.write_text("v 0 0 0\n")
    with raises_naming(path, "'.obj'", *SUFFIXES):
        read_cloud(path)


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nowhere.ply"
    with raises_naming(path, "file not found"):
        read_cloud(path)


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_garbage(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"garbage{suffix}"
    path.write_bytes(np.random.default_rng(2).bytes(300))
    with raises_naming(path):
        read_cloud(path)


@pytest.mark.parametrize("name", ["trimesh.ply", "cloud_binary.pcd", "cloud.npy"])
def test_truncated_binary(tmp_path: Path, points: np.ndarray, name: str) -> None:
    path = tmp_path / name
    if name.endswith(".ply"):
        path.write_bytes(trimesh.PointCloud(points).export(file_type="ply", encoding="binary"))
    elif name.endswith(".pcd"):
        write_pcd(path, points, "binary")
    else:
        np.save(path, points)
    path.write_bytes(path.read_bytes()[:-10])
    with raises_naming(path, "50"):
        read_cloud(path)


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_fewer_values_than_header(tmp_path: Path, points: np.ndarray, suffix: str) -> None:
    path = tmp_path / f"short{suffix}"
    if suffix == ".ply":
        path.write_bytes(trimesh.PointCloud(points).export(file_type="ply", encoding="ascii"))
    else:
        write_pcd(path, points, "ascii")
    path.write_text("\n".join(path.read_text().splitlines()[:-3]))
    with raises_naming(path, "truncated", "50"):
        read_cloud(path)


def test_bad_text_values(tmp_path: Path) -> None:
    xyz = tmp_path / "bad.xyz"
    xyz.write_text("0 0 0\n1 2\n")
    with raises_naming(xyz, "line 2"):
        read_cloud(xyz)
    ply = tmp_path / "bad.ply"
    ply.write_text(
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
        "property float z\nend_header\n0 0 0\n1 two 3\n"
    )
    with raises_naming(ply, "not a number"):
        read_cloud(ply)


def test_pcd_header_problems(tmp_path: Path, points: np.ndarray) -> None:
    path = tmp_path / "compressed.pcd"
    write_pcd(path, points, "binary_compressed")
    with raises_naming(path, "binary_compressed", "not supported", "pcl_convert_pcd_ascii_binary"):
        read_cloud(path)
    no_z = tmp_path / "no_z.pcd"
    no_z.write_text("FIELDS x y\nSIZE 4 4\nTYPE F F\nPOINTS 1\nDATA ascii\n1 2\n")
    with raises_naming(no_z, "lack z"):
        read_cloud(no_z)


def test_nan_points(tmp_path: Path, points: np.ndarray) -> None:
    points[[3, 7], 1] = np.nan
    points[9, 0] = np.inf
    path = tmp_path / "nan.npy"
    np.save(path, points)
    with raises_naming(path, "3 of 50 points", "drop them"):
        read_cloud(path)
    pcd = tmp_path / "nan.pcd"
    write_pcd(pcd, points, "ascii")
    with raises_naming(pcd, "3 of 50 points"):
        read_cloud(pcd)


@pytest.mark.parametrize("shape", [(10, 4), (30,), (2, 5, 3)])
def test_npy_wrong_shape(tmp_path: Path, shape: tuple[int, ...]) -> None:
    path = tmp_path / "wrong.npy"
    np.save(path, np.zeros(shape))
    with raises_naming(path, str(shape), "(P, 3)"):
        read_cloud(path)


def test_too_few_points(tmp_path: Path, points: np.ndarray) -> None:
    path = tmp_path / "few.npy"
    np.save(path, points[:5])
    with raises_naming(path, "5 points", "at least 10"):
        read_cloud(path, min_points=10)
    empty = tmp_path / "empty.xyz"
    empty.write_text("# nothing here\n")
    with raises_naming(empty, "0 points"):
        read_cloud(empty)


def test_check_cloud() -> None:
    got = check_cloud(np.ones((4, 3), dtype=np.int32), source="arr")
    assert got.dtype == np.float64 and got.shape == (4, 3)
    with raises_naming("arr", "(4, 2)"):
        check_cloud(np.ones((4, 2)), source="arr")
    with raises_naming("arr", "expected numbers"):
        check_cloud(np.full((4, 3), "a"), source="arr")


# ---- table frame --------------------------------------------------------------------------

BOX_CENTRE = np.array([0.1, -0.05])
BOX_EXTENTS = np.array([0.06, 0.04, 0.10])


def box_surface(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) points on the four sides and the top of the box standing on z = 0 (world)."""
    half = BOX_EXTENTS / 2
    p = rng.uniform(-1, 1, size=(n, 3)) * half
    face = rng.integers(0, 5, size=n)  # 0..3: sides at -x, +x, -y, +y; 4: top
    p[face == 0, 0], p[face == 1, 0] = -half[0], half[0]
    p[face == 2, 1], p[face == 3, 1] = -half[1], half[1]
    p[face == 4, 2] = half[2]
    return p + [*BOX_CENTRE, half[2]]


def look_at(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World-to-camera (4, 4) for an OpenGL-like camera: x right, y up, looking along -z."""
    back = (position - target) / np.linalg.norm(position - target)
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    rotation = np.stack([right, np.cross(back, right), back])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rotation, -rotation @ position
    return T


def test_table_frame_from_camera() -> None:
    rng = np.random.default_rng(3)
    table = rng.uniform(-0.3, 0.3, size=(6000, 3)) * [1, 1, 0]
    table[:, 2] = rng.uniform(-0.001, 0.001, size=len(table))  # noise below the 2 mm cut
    scene = np.concatenate([table, box_surface(rng, 2000)])
    elevation, azimuth = np.radians(45), np.radians(-120)
    direction = np.array(
        [
            np.cos(elevation) * np.cos(azimuth),
            np.cos(elevation) * np.sin(azimuth),
            np.sin(elevation),
        ]
    )
    target = np.array([*BOX_CENTRE, 0.05])
    world_to_camera = look_at(target + 0.5 * direction, target)
    cloud = transform_points(world_to_camera, rng.permutation(scene))

    objects, camera_to_table = table_frame_from_camera(cloud, source="scene")

    rotation = camera_to_table[:3, :3]
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    np.testing.assert_array_equal(camera_to_table[3], [0, 0, 0, 1])
    in_table = transform_points(camera_to_table, cloud)
    np.testing.assert_allclose(objects, in_table[in_table[:, 2] > 0.002])
    z = objects[:, 2]
    assert z.min() >= -0.003 and z.max() <= 0.103 and z.max() >= 0.097
    world_to_table = camera_to_table @ world_to_camera
    np.testing.assert_allclose(world_to_table[2, :3], [0, 0, 1], atol=0.01)  # table normal
    box_foot = transform_points(world_to_table, np.array([[*BOX_CENTRE, 0.0]]))[0]
    assert np.abs(box_foot[:2]).max() < 0.01 and abs(box_foot[2]) < 0.003
    assert np.abs(objects[:, :2].mean(axis=0)).max() < 0.01
    # No table point remains: all lie within the box's footprint (half-diagonal 3.6 cm).
    assert np.linalg.norm(objects[:, :2], axis=1).max() < 0.036 + 0.003
    assert len(objects) > 0.95 * 2000
    # The camera's x axis is horizontal, so it is the table frame's x axis.
    assert rotation[0] @ [1.0, 0.0, 0.0] > 0.999


def test_table_frame_errors() -> None:
    rng = np.random.default_rng(4)
    with raises_naming("cube", "no table plane found"):
        table_frame_from_camera(rng.uniform(-0.5, 0.5, size=(2000, 3)) + [0, 0, -1], source="cube")
    flat = rng.uniform(-0.3, 0.3, size=(500, 3)) * [1, 1, 0] + [0, 0, -0.5]
    with raises_naming("flat", "nothing on the table"):
        table_frame_from_camera(flat, source="flat")
    line = np.linspace(0, 1, 30)[:, None] * [[0.1, 0.2, -0.3]]
    with raises_naming("line", "no table plane found"):
        table_frame_from_camera(line, source="line")
    with raises_naming("tiny", "2 points", "at least 3"):
        table_frame_from_camera(np.zeros((2, 3)), source="tiny")
