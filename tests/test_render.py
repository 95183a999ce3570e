"""Virtual depth camera: hand-checked geometry on a 5 cm cube resting on the table."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from l2g.data import render
from l2g.data.render import (
    Intrinsics,
    Renderer,
    depth_to_points,
    look_at_poses,
    remove_table,
    render_depth,
    render_views,
    sample_camera_poses,
    visible_contacts,
)

SIDE = 0.05  # m
SMALL = Intrinsics.from_fov(80, 60, 40.0)


@pytest.fixture(scope="module")
def cube() -> trimesh.Trimesh:
    mesh = trimesh.creation.box((SIDE, SIDE, SIDE))
    mesh.apply_translation([0.0, 0.0, SIDE / 2])
    return mesh


def top_down(height: float = 0.5) -> np.ndarray:
    return look_at_poses(np.array([0.3]), np.array([np.pi / 2]), np.array([height]), np.zeros(3))[0]


def test_intrinsics_from_fov():
    k = Intrinsics.from_fov(640, 480, 60.0)
    assert k.fx == k.fy == pytest.approx(240.0 / np.tan(np.radians(30.0)))
    assert (k.cx, k.cy) == (319.5, 239.5)
    np.testing.assert_allclose(k.matrix, [[k.fx, 0, 319.5], [0, k.fy, 239.5], [0, 0, 1]])


def test_back_projection_convention():
    k = Intrinsics(width=5, height=5, fx=100.0, fy=100.0, cx=2.0, cy=2.0)
    pose = look_at_poses(np.array([0.7]), np.array([0.4]), np.array([0.5]), np.zeros(3))[0]
    depth = np.zeros((5, 5))
    depth[2, 2] = 0.7  # the principal point: on the camera axis, 0.7 m in front
    depth[2, 3] = 0.7  # one column right: +X of the camera
    depth[1, 2] = 0.7  # one row up in the image: +Y of the camera
    points = depth_to_points(depth, k, pose)  # row-major: (1, 2), (2, 2), (2, 3)
    origin, x_cam, y_cam, z_cam = pose[:3, 3], pose[:3, 0], pose[:3, 1], pose[:3, 2]
    np.testing.assert_allclose(points[1], origin - 0.7 * z_cam, atol=1e-12)
    np.testing.assert_allclose(points[2], origin - 0.7 * z_cam + 0.007 * x_cam, atol=1e-12)
    np.testing.assert_allclose(points[0], origin - 0.7 * z_cam + 0.007 * y_cam, atol=1e-12)
    # the camera is 0.5 m from the world origin it looks at: 0.7 m in is 0.2 m beyond it
    np.testing.assert_allclose(points[1], -0.2 * origin / 0.5, atol=1e-12)


def test_top_down_view_sees_the_top_face_and_the_table(cube):
    pose = top_down(0.5)
    depth = Renderer(cube).render(pose, SMALL)
    assert depth.shape == (60, 80)
    on_cube = depth < 0.5 - 1e-9
    np.testing.assert_allclose(depth[on_cube], 0.45, atol=1e-12)  # z-depth of the top face
    np.testing.assert_allclose(depth[~on_cube], 0.5, atol=1e-12)  # the table everywhere else
    points = depth_to_points(depth, SMALL, pose)
    assert len(points) == 60 * 80
    top = remove_table(points)
    assert len(top) == on_cube.sum() > 50
    np.testing.assert_allclose(top[:, 2], SIDE, atol=1e-12)
    assert np.all(np.abs(top[:, :2]) <= SIDE / 2 + 1e-12)
    np.testing.assert_allclose(points[~on_cube.reshape(-1), 2], 0.0, atol=1e-12)


def test_oblique_points_lie_on_the_cube(cube):
    pose = look_at_poses(np.array([0.5]), np.radians([35.0]), np.array([0.4]), np.zeros(3))[0]
    points = remove_table(depth_to_points(render_depth(cube, pose, SMALL), SMALL, pose))
    assert len(points) > 50
    centred = np.abs(points - [0.0, 0.0, SIDE / 2])
    np.testing.assert_allclose(centred.max(axis=1), SIDE / 2, atol=1e-9)  # on a face
    assert np.all(points[:, 2] > 0.002)


def test_no_table_means_no_return(cube):
    depth = Renderer(cube, table=False).render(top_down(0.5), SMALL)
    assert np.all((depth == 0.0) | (np.abs(depth - 0.45) < 1e-12))
    assert (depth == 0.0).sum() > (depth > 0.0).sum()


def test_camera_poses_look_at_the_target_on_the_hemisphere():
    target = np.array([0.0, 0.0, 0.05])
    poses = sample_camera_poses(
        200, np.random.default_rng(0), elevation_deg=(20, 70), distance=(0.4, 0.6), target=target
    )
    assert poses.shape == (200, 4, 4)
    rot = poses[:, :3, :3]
    np.testing.assert_allclose(
        rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    np.testing.assert_allclose(poses[:, 3], np.broadcast_to([0, 0, 0, 1], (200, 4)))
    offset = poses[:, :3, 3] - target
    dist = np.linalg.norm(offset, axis=1)
    np.testing.assert_allclose(-rot[:, :, 2], -offset / dist[:, None], atol=1e-12)  # -Z at target
    assert np.all((dist >= 0.4) & (dist <= 0.6))
    elevation = np.degrees(np.arcsin(offset[:, 2] / dist))
    assert np.all((elevation >= 20 - 1e-9) & (elevation <= 70 + 1e-9))
    assert elevation.min() < 25 and elevation.max() > 65
    np.testing.assert_allclose(rot[:, 2, 0], 0.0, atol=1e-12)  # camera +X horizontal
    assert np.all(rot[:, 2, 1] > 0)  # image +Y points up
    fixed = sample_camera_poses(3, np.random.default_rng(1), elevation_deg=90, distance=0.5)
    np.testing.assert_allclose(fixed[:, :3, 3], np.broadcast_to([0, 0, 0.5], (3, 3)), atol=1e-12)
    np.testing.assert_allclose(fixed[:, :3, 2], np.broadcast_to([0, 0, 1], (3, 3)), atol=1e-12)


def test_render_views_layout_determinism_and_noise(cube):
    kwargs = dict(intrinsics=SMALL, elevation_deg=(30, 60), distance=(0.3, 0.4))
    views = render_views(cube, 3, np.random.default_rng(7), **kwargs)
    assert set(views) == {"points", "offsets", "camera_poses", "K", "image_size"}
    assert views["points"].dtype == np.float32 and views["points"].shape[1] == 3
    assert views["offsets"].dtype == np.int64 and views["offsets"][0] == 0
    assert views["offsets"][-1] == len(views["points"]) and np.all(np.diff(views["offsets"]) > 50)
    assert views["camera_poses"].shape == (3, 4, 4)
    np.testing.assert_array_equal(views["K"], SMALL.matrix)
    np.testing.assert_array_equal(views["image_size"], [80, 60])
    assert views["points"][:, 2].min() > 0.002  # table removed
    again = render_views(cube, 3, np.random.default_rng(7), **kwargs)
    for key in views:
        np.testing.assert_array_equal(views[key], again[key])
    other = render_views(cube, 3, np.random.default_rng(8), **kwargs)
    assert not np.array_equal(other["camera_poses"], views["camera_poses"])
    noisy = render_views(cube, 3, np.random.default_rng(7), noise_std=0.002, **kwargs)
    np.testing.assert_array_equal(noisy["offsets"], views["offsets"])
    np.testing.assert_array_equal(noisy["camera_poses"], views["camera_poses"])
    shift = noisy["points"].astype(np.float64) - views["points"]
    assert 0.0005 < np.linalg.norm(shift, axis=1).mean() < 0.005
    rays = views["points"] - np.repeat(
        views["camera_poses"][:, :3, 3], np.diff(views["offsets"]), axis=0
    )
    cross = np.cross(shift, rays / np.linalg.norm(rays, axis=1, keepdims=True))
    assert np.abs(cross).max() < 1e-5  # noise moves points along their rays


def test_visible_contacts():
    points = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    contacts = np.array(
        [
            [[0.003, 0.0, 0.0], [0.5, 0.0, 0.0]],
            [[1.0, 0.0036, 0.0], [1.0, 0.0, 0.0034]],
        ]
    )
    seen = visible_contacts(points, contacts)
    np.testing.assert_array_equal(seen, [[True, False], [False, True]])
    wider = visible_contacts(points, contacts, radius=0.004)
    np.testing.assert_array_equal(wider, [[True, False], [True, True]])
    assert visible_contacts(np.zeros((0, 3)), contacts).shape == (2, 2)


def test_fallback_without_embree_warns_and_agrees(cube, monkeypatch):
    k = Intrinsics.from_fov(16, 12, 40.0)
    pose = top_down(0.3)
    fast = Renderer(cube).render(pose, k)
    monkeypatch.setattr(render.trimesh.ray, "has_embree", False)
    with pytest.warns(RuntimeWarning, match="embreex"):
        slow = Renderer(cube)
    np.testing.assert_allclose(slow.render(pose, k), fast, atol=1e-12)
