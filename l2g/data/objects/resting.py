"""Stable resting poses found by dropping the object in the simulator.

The object is dropped n_drops times from random orientations onto plane.urdf in one
pybullet DIRECT world (all drops at once, spread apart on a grid so they never meet),
until every copy has settled. What rests on a plane is the object's convex hull: a pose
is stable or not by its hull and its centre of mass alone, so the drops use the hull of
the collision parts (one convex shape: 30-50 times faster than 100 parts) with the
object's own mass, centre of mass and inertia (realistic density).

A settled orientation is summarised, up to a rotation about world z, by the object-frame
direction that points up; these are clustered (within POSE_ANGLE_TOL). Clusters that
look the same from above (same height, centre-of-mass height, mean hull-surface height
and inertia about the vertical, within POSE_MATCH) are one pose: a cylinder lying on its
side at any roll, a box on opposite faces, mirror-image poses. Each pose's frequency is
the share of settled drops that ended in it.
"""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pybullet
import pybullet_data
import trimesh
from scipy.spatial.transform import Rotation

from l2g.data.objects.collision import convex_hull, union_mesh
from l2g.data.objects.urdf import write_convex_parts_obj

REALISTIC_DENSITY = 500.0  # kg/m^3: between wood and plastic household objects
N_DROPS = 16
MAX_POSES = 4
MIN_FREQUENCY = 0.05  # poses reached by fewer drops are dropped (at least one pose is kept)
POSE_ANGLE_TOL = np.deg2rad(10.0)  # up-directions closer than this are the same pose
POSE_MATCH = 0.02  # relative: poses whose signatures (see _signature) agree this well merge
DROP_HEIGHT = 0.02  # m, lowest point above the plane at release
SETTLE_TIME = 4.0  # s of simulated time at most
MIN_SETTLE_CHECKS = 5  # velocities are checked every 0.1 s, from 0.5 s on (after landing)
STILL_CHECKS = 3  # settled = at rest at this many checks in a row
# Settled: vertical speed and tilting rate (about horizontal axes) below these; sliding
# or spinning about the vertical does not change the pose.
LINEAR_REST = 2e-3  # m/s
ANGULAR_REST = 5e-2  # rad/s
# Lateral friction as in the grasp simulator (REFERENCE.md); its spinning and rolling
# friction (0.1 each, a 10 cm lever arm in Bullet) would hold a dropped box on an edge,
# so drops use small realistic values.
LATERAL_FRICTION, SPINNING_FRICTION, ROLLING_FRICTION = 0.5, 0.002, 0.001


def resting_poses(
    mesh: trimesh.Trimesh,
    parts: Sequence[trimesh.Trimesh],
    n_drops: int = N_DROPS,
    rng: np.random.Generator | None = None,
    density: float = REALISTIC_DENSITY,
    max_poses: int = MAX_POSES,
    min_frequency: float = MIN_FREQUENCY,
) -> list[tuple[np.ndarray, float]]:
    """Distinct stable poses, most frequent first: [(rotation (3, 3), frequency)].

    rotation turns the object, in the frame of mesh and parts, into the pose: the
    smallest rotation that brings the pose's up-direction to world z, then the yaw that
    aligns the footprint's smallest bounding rectangle with x (longer side) and y; apply
    it with place_resting. frequency: the share of settled drops that ended in the pose.
    Mass and inertia come from the mesh if watertight, else from the parts' union.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    solid = mesh if mesh.is_watertight and mesh.volume > 0 else union_mesh(parts)
    centre = solid.center_mass
    inertia = solid.moment_inertia * density  # trimesh: about the centre of mass, density 1
    moments, axes = np.linalg.eigh(inertia)
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1.0
    # Body frame: principal axes at the centre of mass (so the inertia is diagonal).
    points = (np.vstack([p.vertices for p in parts]) - centre) @ axes
    support = np.unique(np.argmax(points @ _SUPPORT_DIRECTIONS.T, axis=0))
    hull = convex_hull(points[support])
    points = hull.vertices
    spacing = 2.0 * float(np.linalg.norm(points, axis=1).max()) + 0.1
    starts = Rotation.random(n_drops, random_state=rng)

    client = pybullet.connect(pybullet.DIRECT)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "parts.obj"
            write_convex_parts_obj(path, [hull])
            final = _drop(client, path, points, starts, solid.volume * density, moments, spacing)
    finally:
        pybullet.disconnect(client)

    settled = [q for q in final if q is not None]
    if not settled:
        return []
    # World orientation of the mesh frame: body rotation times axes^T.
    to_world = [Rotation.from_quat(q).as_matrix() @ axes.T for q in settled]
    up = np.array([r.T @ [0.0, 0.0, 1.0] for r in to_world])
    world_hull = trimesh.Trimesh(hull.vertices @ axes.T + centre, hull.faces, process=False)
    poses: list[tuple[np.ndarray, float, np.ndarray]] = []
    for members in _cluster(up, POSE_ANGLE_TOL):
        medoid = up[members][np.argmax((up[members] @ up[members].T).sum(axis=1))]
        rotation = _rotation_to_z(medoid)
        rotation = _yaw_to_footprint(world_hull.vertices @ rotation.T) @ rotation
        signature = _signature(world_hull, centre, inertia, rotation)
        share = len(members) / len(up)
        for k, (_, seen, known) in enumerate(poses):
            if np.all(np.abs(signature - known) <= POSE_MATCH * np.maximum(np.abs(known), 1e-3)):
                poses[k] = (poses[k][0], seen + share, known)
                break
        else:
            poses.append((rotation, share, signature))
    poses.sort(key=lambda pose: -pose[1])
    kept = [(r, f) for r, f, _ in poses if f >= min_frequency] or [poses[0][:2]]
    return kept[:max_poses]


def _signature(hull, centre, inertia, rotation) -> np.ndarray:
    """Yaw- and mirror-invariant description of a pose: height, centre-of-mass height and
    the hull surface's area-weighted mean height (both above the lowest point), and the
    inertia about the vertical."""
    z = (hull.vertices @ rotation.T)[:, 2]
    surface = (hull.triangles_center @ rotation.T)[:, 2]
    up = rotation.T @ [0.0, 0.0, 1.0]
    return np.array(
        [
            np.ptp(z),
            (rotation @ centre)[2] - z.min(),
            np.average(surface, weights=hull.area_faces) - z.min(),
            up @ inertia @ up,
        ]
    )


def _fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


# The drop shape is the hull of the parts' support points in these directions: at most
# 400 vertices (a hull of 1000+ vertices costs 3x more per contact for no change in pose).
_SUPPORT_DIRECTIONS = _fibonacci_sphere(400)


def place_resting(
    mesh: trimesh.Trimesh, parts: Sequence[trimesh.Trimesh], rotation: np.ndarray
) -> tuple[trimesh.Trimesh, list[trimesh.Trimesh]]:
    """Mesh and parts rotated by `rotation` (3, 3), then moved so that the mesh's bounding
    box is centred at x, y = 0 with its bottom at z = 0 (the bounding box, not the centre
    of mass: the dataset convention, and what the camera crop assumes)."""
    rotation = np.asarray(rotation, dtype=np.float64)
    vertices = mesh.vertices @ rotation.T
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    shift = -np.array([(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, lo[2]])
    placed = trimesh.Trimesh(vertices + shift, mesh.faces, process=False)
    moved = [
        trimesh.Trimesh(p.vertices @ rotation.T + shift, p.faces, process=False) for p in parts
    ]
    return placed, moved


def _drop(client, path, points, starts, mass, moments, spacing) -> list:
    """Drop copies at the start orientations; final quaternions (xyzw), None if unsettled."""
    pybullet.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)
    pybullet.setGravity(0.0, 0.0, -9.8, physicsClientId=client)
    pybullet.loadURDF("plane.urdf", physicsClientId=client)
    shape = pybullet.createCollisionShape(
        pybullet.GEOM_MESH, fileName=str(path), physicsClientId=client
    )
    side = int(np.ceil(np.sqrt(len(starts))))
    bodies = []
    for i, start in enumerate(starts):
        low = (points @ start.as_matrix().T)[:, 2].min()
        position = [spacing * (i % side), spacing * (i // side), DROP_HEIGHT - low]
        body = pybullet.createMultiBody(
            baseMass=mass,
            baseCollisionShapeIndex=shape,
            basePosition=position,
            baseOrientation=start.as_quat(),
            physicsClientId=client,
        )
        pybullet.changeDynamics(
            body,
            -1,
            localInertiaDiagonal=list(moments),
            lateralFriction=LATERAL_FRICTION,
            spinningFriction=SPINNING_FRICTION,
            rollingFriction=ROLLING_FRICTION,
            physicsClientId=client,
        )
        bodies.append(body)
    still = np.zeros(len(bodies), dtype=int)
    for check in range(int(SETTLE_TIME * 240) // 24):
        for _ in range(24):
            pybullet.stepSimulation(physicsClientId=client)
        if check < MIN_SETTLE_CHECKS:
            continue
        for i, body in enumerate(bodies):
            linear, angular = pybullet.getBaseVelocity(body, physicsClientId=client)
            rest = abs(linear[2]) < LINEAR_REST and np.hypot(*angular[:2]) < ANGULAR_REST
            still[i] = still[i] + 1 if rest else 0
        if (still >= STILL_CHECKS).all():
            break
    return [
        pybullet.getBasePositionAndOrientation(body, physicsClientId=client)[1]
        if still[i] >= STILL_CHECKS
        else None
        for i, body in enumerate(bodies)
    ]


def _cluster(directions: np.ndarray, angle: float) -> list[np.ndarray]:
    """Greedy clusters of unit vectors: repeatedly take the vector with the most others
    within `angle`, as one cluster with them; largest first."""
    close = directions @ directions.T >= np.cos(angle)
    left = np.ones(len(directions), dtype=bool)
    clusters = []
    while left.any():
        counts = (close & left[None, :]).sum(axis=1) * left
        centre = int(np.argmax(counts))
        members = np.flatnonzero(close[centre] & left)
        clusters.append(members)
        left[members] = False
    return clusters


def _yaw_to_footprint(points: np.ndarray) -> np.ndarray:
    """Rotation about z that aligns the footprint's smallest-area bounding rectangle with
    x (its longer side) and y: boxes come out axis-aligned, and the bounding box used to
    centre the object is tight."""
    transform, extents = trimesh.bounds.oriented_bounds_2D(points[:, :2])
    yaw = np.arctan2(transform[1, 0], transform[0, 0])
    if extents[1] > extents[0] + 1e-9:
        yaw += np.pi / 2.0
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rotation_to_z(up: np.ndarray) -> np.ndarray:
    """The smallest rotation taking the unit vector `up` to +z."""
    up = up / np.linalg.norm(up)
    axis = np.cross(up, [0.0, 0.0, 1.0])
    s, c = np.linalg.norm(axis), float(up[2])
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    return Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()
