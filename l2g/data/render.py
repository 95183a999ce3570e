"""Virtual depth camera: partial point clouds of a mesh resting on the table.

World frame as in REFERENCE.md: table plane z = 0, z up, metres. Angles in degrees where
the name says so (`*_deg`), radians otherwise.

Camera convention (OpenGL style, the released data's back-projection): the camera looks
along its own -Z, +X to the right and +Y up in the image. A pixel at column x, row y with
depth d (metres along the camera's viewing axis, i.e. z-depth, not ray length) is the
camera-frame point ((x - cx) d / fx, -(y - cy) d / fy, -d); a camera-to-world pose (4, 4)
takes it to the world. Rays are cast through integer pixel coordinates, so rendering and
back-projection are exact inverses of each other.

Depth images hold 0 where a ray hits nothing (no return, as real depth sensors report).
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass
from typing import Union

import numpy as np
import trimesh
from scipy.spatial import cKDTree

TABLE_Z_MIN = 0.002  # m, points at or below this height are table (L2G's input cleaning)
VISIBLE_RADIUS = 0.0035  # m, a contact is visible if a cloud point lies this close (L2G)

# either intersector class: trimesh's embree one, or its pure-numpy fallback
RayMeshIntersector = Union[
    "trimesh.ray.ray_pyembree.RayMeshIntersector", "trimesh.ray.ray_triangle.RayMeshIntersector"
]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics: image size in pixels, focal lengths and principal point in pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fov(cls, width: int, height: int, fov_y_deg: float) -> Intrinsics:
        """Square pixels with a vertical field of view `fov_y_deg` (degrees).

        The principal point is the image centre in pixel-index coordinates,
        ((width - 1) / 2, (height - 1) / 2), so the optical axis passes through the middle.
        """
        fy = (height / 2.0) / np.tan(np.radians(fov_y_deg) / 2.0)
        return cls(width, height, float(fy), float(fy), (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) camera matrix K."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )


def _range(value: float | tuple[float, float]) -> tuple[float, float]:
    if np.isscalar(value):
        return float(value), float(value)
    lo, hi = value
    if lo > hi:
        raise ValueError(f"range ({lo}, {hi}) has its minimum above its maximum")
    return float(lo), float(hi)


def look_at_poses(
    azimuth: np.ndarray, elevation: np.ndarray, distance: np.ndarray, target: np.ndarray
) -> np.ndarray:
    """(V,) azimuths, elevations (radians), distances (m), target (3,) -> (V, 4, 4) poses.

    Camera-to-world, OpenGL style: camera -Z points at the target, camera +X is horizontal
    (the direction of increasing azimuth), so +Y points up in the image; well defined at
    elevation pi/2 too.
    """
    ca, sa = np.cos(azimuth), np.sin(azimuth)
    ce, se = np.cos(elevation), np.sin(elevation)
    z_axis = np.stack([ce * ca, ce * sa, se], axis=-1)  # from the target to the camera
    x_axis = np.stack([-sa, ca, np.zeros_like(sa)], axis=-1)
    y_axis = np.cross(z_axis, x_axis)
    poses = np.tile(np.eye(4), (len(azimuth), 1, 1))
    poses[:, :3, 0] = x_axis
    poses[:, :3, 1] = y_axis
    poses[:, :3, 2] = z_axis
    poses[:, :3, 3] = np.asarray(target, dtype=np.float64) + distance[:, None] * z_axis
    return poses


def sample_camera_poses(
    n_views: int,
    rng: np.random.Generator,
    elevation_deg: float | tuple[float, float] = (20.0, 70.0),
    distance: float | tuple[float, float] = (0.4, 0.6),
    target: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """(V, 4, 4) camera-to-world poses on the upper hemisphere around `target`, looking at it.

    Azimuth uniform in [0, 2 pi), elevation (degrees above the table plane) uniform in
    `elevation_deg`, distance (m, camera centre to target) uniform in `distance`; a float
    fixes the value. Elevation 90 (straight down) is allowed.
    """
    el_lo, el_hi = _range(elevation_deg)
    d_lo, d_hi = _range(distance)
    if not (0.0 <= el_lo and el_hi <= 90.0):
        raise ValueError(f"elevation_deg {elevation_deg} must lie within [0, 90] degrees")
    if d_lo <= 0.0:
        raise ValueError(f"distance {distance} must be positive (metres)")
    azimuth = rng.uniform(0.0, 2.0 * np.pi, n_views)
    elevation = np.radians(rng.uniform(el_lo, el_hi, n_views))
    dist = rng.uniform(d_lo, d_hi, n_views)
    return look_at_poses(azimuth, elevation, dist, np.asarray(target, dtype=np.float64))


@functools.lru_cache(maxsize=8)
def _camera_rays(intrinsics: Intrinsics) -> np.ndarray:
    """(H, W, 3) camera-frame ray directions with unit z-depth (read-only, cached)."""
    rays = np.empty((intrinsics.height, intrinsics.width, 3))
    rays[..., 0] = ((np.arange(intrinsics.width) - intrinsics.cx) / intrinsics.fx)[None, :]
    rays[..., 1] = (-(np.arange(intrinsics.height) - intrinsics.cy) / intrinsics.fy)[:, None]
    rays[..., 2] = -1.0
    rays.flags.writeable = False
    return rays


def ray_intersector(mesh: trimesh.Trimesh) -> RayMeshIntersector:
    """trimesh's embree ray intersector for `mesh`; without embreex, a warning and trimesh's
    pure-numpy intersector (same results, orders of magnitude slower)."""
    if trimesh.ray.has_embree:
        return trimesh.ray.ray_pyembree.RayMeshIntersector(mesh)
    warnings.warn(
        "embreex is not importable, so ray casting falls back to trimesh's pure-numpy ray "
        "caster (orders of magnitude slower); install embreex to fix this",
        RuntimeWarning,
        stacklevel=3,
    )
    return trimesh.ray.ray_triangle.RayMeshIntersector(mesh)


class Renderer:
    """Ray-cast depth images of one mesh on the table, reusing its BVH across views.

    mesh: the object in the world frame, metres, resting on z = 0. The table is the square
    z = 0, |x|, |y| <= `table_half_extent` (m): a large quad, intersected analytically
    (exact, and cheaper than casting the ~90% of pixels that only see the table through
    the BVH). Only the pixels inside the projection of the mesh's bounding box are cast
    against the mesh. Uses trimesh's embree intersector; without embreex it warns and falls
    back to trimesh's (much slower) pure-numpy intersector.
    """

    def __init__(self, mesh: trimesh.Trimesh, table: bool = True, table_half_extent: float = 1.0):
        self.mesh = trimesh.Trimesh(
            np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces), process=False
        )
        self.table = table
        self.table_half_extent = float(table_half_extent)
        self.intersector = ray_intersector(self.mesh)
        self._plane_normals = self.mesh.face_normals
        self._plane_offsets = np.einsum("ij,ij->i", self._plane_normals, self.mesh.triangles[:, 0])
        lo, hi = self.mesh.bounds
        self._corners = np.array(
            [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        )

    def _mesh_window(self, pose: np.ndarray, intrinsics: Intrinsics) -> tuple[slice, slice]:
        """Rows and columns of the pixels whose rays can hit the mesh's bounding box."""
        cam = (self._corners - pose[:3, 3]) @ pose[:3, :3]
        if np.any(cam[:, 2] > -1e-6):  # a corner at or behind the image plane: cast every ray
            return slice(0, intrinsics.height), slice(0, intrinsics.width)
        x = intrinsics.cx + intrinsics.fx * cam[:, 0] / -cam[:, 2]
        y = intrinsics.cy - intrinsics.fy * cam[:, 1] / -cam[:, 2]
        c0, c1 = max(int(np.floor(x.min())), 0), min(int(np.ceil(x.max())) + 1, intrinsics.width)
        r0, r1 = max(int(np.floor(y.min())), 0), min(int(np.ceil(y.max())) + 1, intrinsics.height)
        return slice(r0, max(r0, r1)), slice(c0, max(c0, c1))

    def render(self, pose: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
        """(4, 4) camera-to-world pose -> (H, W) float64 z-depth in metres, 0 where no hit.

        One ray per pixel, first hit; the hit distance is recomputed in float64 against the
        hit triangle's plane (embree works in float32).
        """
        rays = _camera_rays(intrinsics)
        rotation, origin = pose[:3, :3], pose[:3, 3]
        if self.table:
            depth = self._table_depth(rays, rotation, origin)
        else:
            depth = np.zeros(rays.shape[:2])
        rows, cols = self._mesh_window(pose, intrinsics)
        directions = rays[rows, cols].reshape(-1, 3) @ rotation.T
        if len(directions) == 0:
            return depth
        tri = self.intersector.intersects_first(
            np.broadcast_to(origin, directions.shape), directions
        )
        hit = np.flatnonzero(tri >= 0)
        tri = tri[hit]
        normals = self._plane_normals[tri]
        numerator = self._plane_offsets[tri] - normals @ origin
        denominator = np.einsum("ij,ij->i", normals, directions[hit])
        with np.errstate(divide="ignore", invalid="ignore"):
            t = numerator / denominator  # along a ray with unit z-depth, so t is the depth
        window = depth[rows, cols].reshape(-1)
        before = window[hit]
        t = np.where(np.isfinite(t) & (t > 0.0) & ((before == 0.0) | (t < before)), t, before)
        window[hit] = t
        depth[rows, cols] = window.reshape(depth[rows, cols].shape)
        return depth

    def _table_depth(
        self, rays: np.ndarray, rotation: np.ndarray, origin: np.ndarray
    ) -> np.ndarray:
        """(H, W) z-depth of the table square z = 0 along camera rays (H, W, 3), 0 if missed."""
        world = rotation @ rays.reshape(-1, 3).T  # (3, H*W), rays with unit z-depth
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.divide(-origin[2], world[2])
            x, y = world[0], world[1]
            x *= t
            x += origin[0]
            y *= t
            y += origin[1]
        e = self.table_half_extent
        missed = ~((t > 0.0) & (np.abs(x) <= e) & (np.abs(y) <= e))  # True where t is nan or inf
        t[missed] = 0.0
        return t.reshape(rays.shape[:2])


def render_depth(
    mesh: trimesh.Trimesh, pose: np.ndarray, intrinsics: Intrinsics, table: bool = True
) -> np.ndarray:
    """One (H, W) z-depth image (m, 0 where no hit) of `mesh` from a (4, 4) camera-to-world
    pose. Builds a fresh BVH: for several views use `Renderer(mesh).render`."""
    return Renderer(mesh, table=table).render(pose, intrinsics)


def add_depth_noise(depth: np.ndarray, noise_std: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W) depth + Gaussian noise of `noise_std` (m) on the pixels that hit something.

    Noise on z-depth moves a back-projected point along its pixel's ray. Noisy depths are
    kept positive so that a hit never turns into "no return".
    """
    noisy = depth.copy()
    hit = depth > 0.0
    noisy[hit] = np.maximum(depth[hit] + rng.normal(0.0, noise_std, int(hit.sum())), 1e-6)
    return noisy


def depth_to_points(depth: np.ndarray, intrinsics: Intrinsics, pose: np.ndarray) -> np.ndarray:
    """(H, W) z-depth (m, <= 0 or non-finite = no return) -> (P, 3) world points, float64.

    Pixel (x, y, d) -> ((x - cx) d / fx, -(y - cy) d / fy, -d) in the camera frame, then
    through the (4, 4) camera-to-world pose; points in row-major pixel order.
    """
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(
            f"depth image is {depth.shape}, intrinsics say ({intrinsics.height}, "
            f"{intrinsics.width}) (rows, columns)"
        )
    rows, cols = np.nonzero(np.isfinite(depth) & (depth > 0.0))
    d = depth[rows, cols]
    x = (cols - intrinsics.cx) * d / intrinsics.fx
    y = -(rows - intrinsics.cy) * d / intrinsics.fy
    return np.stack([x, y, -d], axis=-1) @ pose[:3, :3].T + pose[:3, 3]


def remove_table(points: np.ndarray, z_min: float = TABLE_Z_MIN) -> np.ndarray:
    """(P, 3) world points -> the points strictly above `z_min` (m), as L2G drops the table."""
    return points[points[:, 2] > z_min]


def render_views(
    mesh: trimesh.Trimesh,
    n_views: int,
    rng: np.random.Generator,
    intrinsics: Intrinsics,
    elevation_deg: float | tuple[float, float] = (20.0, 70.0),
    distance: float | tuple[float, float] = (0.4, 0.6),
    noise_std: float = 0.0,
    target: tuple[float, float, float] | None = None,
    table: bool = True,
    z_min: float = TABLE_Z_MIN,
) -> dict[str, np.ndarray]:
    """Render `n_views` partial clouds of `mesh` (world frame, m, resting on z = 0).

    Poses from `sample_camera_poses` looking at `target` (default: (0, 0, half the mesh
    height)), all views from one `Renderer` (with the table unless `table=False`); table
    points (z <= `z_min`) removed; optional Gaussian depth noise `noise_std` (m) from `rng`,
    applied after the table test, which uses the clean depth, so noise moves points along
    their rays but never changes which pixels are kept.
    Returns the arrays stored as data/<set>/views/<id>.npz:
      points (sum P_v, 3) float32, world frame, all views concatenated;
      offsets (V + 1,) int64, view v is points[offsets[v]:offsets[v + 1]];
      camera_poses (V, 4, 4) float64, camera-to-world, OpenGL style;
      K (3, 3) float64; image_size (2,) int64 as (width, height) in pixels.
    """
    if target is None:
        target = (0.0, 0.0, float(mesh.bounds[1, 2]) / 2.0)
    poses = sample_camera_poses(n_views, rng, elevation_deg, distance, target)
    renderer = Renderer(mesh, table=table)
    clouds = []
    rays = _camera_rays(intrinsics)
    for pose in poses:
        depth = renderer.render(pose, intrinsics)
        height = pose[2, 3] + depth * (rays @ pose[2, :3])  # world z of each pixel's hit
        depth = np.where(height > z_min, depth, 0.0)  # the table test, on the clean depth
        if noise_std > 0.0:
            depth = add_depth_noise(depth, noise_std, rng)
        clouds.append(depth_to_points(depth, intrinsics, pose))
    offsets = np.zeros(n_views + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(c) for c in clouds])
    points = np.concatenate(clouds) if clouds else np.zeros((0, 3))
    return {
        "points": points.astype(np.float32),
        "offsets": offsets,
        "camera_poses": poses,
        "K": intrinsics.matrix,
        "image_size": np.array([intrinsics.width, intrinsics.height], dtype=np.int64),
    }


def visible_contacts(
    points: np.ndarray, contacts: np.ndarray, radius: float = VISIBLE_RADIUS
) -> np.ndarray:
    """(P, 3) cloud points, (G, 2, 3) contacts -> (G, 2) bool: a cloud point within `radius` (m).

    L2G's visibility rule (3.5 mm). An empty cloud sees nothing.
    """
    contacts = np.asarray(contacts, dtype=np.float64)
    if len(points) == 0:
        return np.zeros(contacts.shape[:2], dtype=bool)
    distances, _ = cKDTree(np.asarray(points, dtype=np.float64)).query(
        contacts.reshape(-1, 3), k=1, distance_upper_bound=radius
    )
    return (distances <= radius).reshape(contacts.shape[:2])
