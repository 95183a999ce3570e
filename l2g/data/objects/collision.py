"""Convex collision parts for the simulator and how far they are from the visual mesh.

pybullet builds one convex hull per `o` block of a collision OBJ, so a concave object is
modelled as a list of convex parts. This module makes such lists (CoACD decomposition, or
one hull per connected body), measures them against the visual mesh with a symmetric
Hausdorff distance, and answers point-in-parts queries (used to check that cavities stay
open). Lengths are metres.
"""

from __future__ import annotations

from collections.abc import Sequence

import coacd
import manifold3d
import numpy as np
import trimesh
from scipy.spatial import ConvexHull, cKDTree

MAX_HAUSDORFF = 0.002  # m: a collision model further than this from its mesh is rejected
MIN_COMPONENT_VOLUME = 1e-10  # m^3 (0.1 mm^3): smaller union components are slivers
UNION_GAP = 5e-5  # m: parts are grown by this before their union (see union_mesh)
HAUSDORFF_SAMPLES = 4000  # surface samples per side for hausdorff_distance
DISTANCE_EDGE = 0.005  # m: triangles are split to this edge length for nearest-surface queries
DISTANCE_FAR = 0.006  # m: beyond this from every triangle centroid a distance is not refined

# CoACD settings: a concavity threshold of 0.05 (CoACD's default; it is relative to the
# mesh's normalised size) with a lighter search than the defaults (which take 15-20 s on
# pybullet's bunny here, against 2-6 s with these for a similar result).
COACD_THRESHOLD = 0.05
COACD_MAX_PARTS = 16
COACD_OPTIONS = {
    "preprocess_mode": "off",
    "resolution": 1000,
    "mcts_nodes": 10,
    "mcts_iterations": 60,
    "mcts_max_depth": 3,
}

coacd.set_log_level("off")


def convex_hull(points: np.ndarray) -> trimesh.Trimesh:
    """Convex hull of points (N, 3) as a closed, outward-facing triangle mesh.

    Built from qhull's triangulated facets (scipy, option Qt) so that the result is
    always watertight, also for nearly coplanar input where trimesh's repair can drop
    faces; points closer than 1e-9 m are merged first.
    """
    points = np.unique(np.round(np.asarray(points, dtype=np.float64), 9), axis=0)
    hull = ConvexHull(points, qhull_options="Qt")
    faces = hull.simplices.copy()
    tri = points[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    flip = (normal * hull.equations[:, :3]).sum(axis=1) < 0
    faces[flip] = faces[flip][:, ::-1]
    used, inverse = np.unique(faces, return_inverse=True)
    return trimesh.Trimesh(points[used], inverse.reshape(-1, 3), process=False)


def convex_decomposition(
    mesh: trimesh.Trimesh,
    threshold: float = COACD_THRESHOLD,
    max_parts: int = COACD_MAX_PARTS,
    seed: int = 0,
) -> list[trimesh.Trimesh]:
    """CoACD approximate convex decomposition of a (preferably watertight) mesh.

    threshold: CoACD's concavity threshold (relative to the mesh size; smaller = more,
    tighter parts); max_parts: upper bound on the number of parts (CoACD merges down to
    it); seed: CoACD's random seed, for determinism. CoACD's log output is silenced.
    """
    result = coacd.run_coacd(
        coacd.Mesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int32)),
        threshold=float(threshold),
        max_convex_hull=int(max_parts),
        seed=int(seed),
        **COACD_OPTIONS,
    )
    return [convex_hull(vertices) for vertices, _ in result]


def convex_hull_parts(mesh: trimesh.Trimesh) -> list[trimesh.Trimesh]:
    """One convex hull per connected body of the mesh (a single hull for one body)."""
    bodies = mesh.split(only_watertight=False) if mesh.body_count > 1 else [mesh]
    return [convex_hull(body.vertices) for body in bodies]


def hull_equations(part: trimesh.Trimesh) -> np.ndarray:
    """Facet planes (F, 4) of a convex part: unit normal n and offset d, n.x + d <= 0 inside."""
    return ConvexHull(np.asarray(part.vertices)).equations


def points_inside_parts(
    points: np.ndarray, parts: Sequence[trimesh.Trimesh], margin: float = 0.0
) -> np.ndarray:
    """(N,) bool: whether each point (N, 3) lies inside at least one convex part.

    A point is inside a part when it is at least `margin` behind every facet plane
    (margin > 0 ignores points on the surface).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    inside = np.zeros(len(points), dtype=bool)
    for part in parts:
        eq = hull_equations(part)
        inside |= np.all(points @ eq[:, :3].T + eq[:, 3] <= -margin, axis=1)
    return inside


def union_mesh(parts: Sequence[trimesh.Trimesh], gap: float = UNION_GAP) -> trimesh.Trimesh:
    """Boolean union of convex parts (manifold3d): the surface the simulator collides with.

    Each part is first grown by about `gap` (m; the hull of its vertices moved along 26
    directions, so every face moves out by 0.8-1x gap): parts that touch along a face
    (wedges, bands) or are separated by a hairline crack (CoACD's parts are, by a few
    micrometres) then overlap, and the union has no internal faces. Components without
    volume (slivers) and inner shells (voids) are dropped: nothing can touch them. The
    union's surface is thus within `gap` of the parts' outer surface.
    """
    offsets = gap * _DIRECTIONS_26
    manifolds = []
    for part in parts:
        grown = (part.vertices[:, None, :] + offsets[None]).reshape(-1, 3)
        manifolds.append(to_manifold(convex_hull(grown)))
    union = manifold3d.Manifold.batch_boolean(manifolds, manifold3d.OpType.Add)
    solid = [c for c in union.decompose() if c.volume() > MIN_COMPONENT_VOLUME]
    if len(solid) == 1:
        return from_manifold(solid[0])
    # the kept components together: their union, disjoint as decompose left them
    # (Manifold.compose, the same for disjoint solids, is gone from manifold3d 4)
    return from_manifold(manifold3d.Manifold.batch_boolean(solid, manifold3d.OpType.Add))


_DIRECTIONS_26 = np.array(
    [
        [i, j, k]
        for i in (-1, 0, 1)
        for j in (-1, 0, 1)
        for k in (-1, 0, 1)
        if (i, j, k) != (0, 0, 0)
    ],
    dtype=np.float64,
)
_DIRECTIONS_26 /= np.linalg.norm(_DIRECTIONS_26, axis=1, keepdims=True)


def to_manifold(mesh: trimesh.Trimesh) -> manifold3d.Manifold:
    return manifold3d.Manifold(
        manifold3d.Mesh(
            vert_properties=np.asarray(mesh.vertices, dtype=np.float32),
            tri_verts=np.asarray(mesh.faces, dtype=np.uint32),
        )
    )


def from_manifold(solid: manifold3d.Manifold) -> trimesh.Trimesh:
    """manifold3d solid -> Trimesh, keeping manifold's vertex topology (merging vertices by
    position can pinch a watertight result where two shells touch at a point or edge)."""
    out = solid.to_mesh()
    return trimesh.Trimesh(
        np.asarray(out.vert_properties[:, :3], dtype=np.float64),
        np.asarray(out.tri_verts, dtype=np.int64),
        process=False,
    )


def sample_surface(mesh: trimesh.Trimesh, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) points uniform over the surface area, drawn with rng (vectorised)."""
    triangles = mesh.triangles
    area = mesh.area_faces
    face = rng.choice(len(triangles), size=n, p=area / area.sum())
    u, v = rng.random((2, n))
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    t = triangles[face]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def max_surface_distance(points: np.ndarray, mesh: trimesh.Trimesh) -> float:
    """The largest distance (m) from the points (N, 3) to the mesh surface.

    The mesh is split into triangles no longer than DISTANCE_EDGE. With d_c a point's
    distance to the nearest triangle centroid (an upper bound: centroids lie on the
    surface) and r the largest centroid-to-corner distance, the nearest triangle has its
    centroid within d_c + r, so testing those triangles exactly (trimesh's closest point
    on a triangle) gives the exact distance. Points are refined in batches by decreasing
    d_c until no remaining bound can beat the running maximum, so most are skipped.
    Points further than DISTANCE_FAR from every centroid keep d_c (at most r too large):
    far beyond any tolerance anyway. Much faster than trimesh.proximity for this use.
    """
    query = _DistanceQuery(mesh)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    bound, _ = query.tree.query(points)
    order = np.argsort(-bound)
    best = 0.0
    for start in range(0, len(order), 256):
        batch = order[start : start + 256]
        if bound[batch[0]] <= best:
            break
        best = max(best, float(query.exact(points[batch], bound[batch]).max()))
    return best


class _DistanceQuery:
    """The subdivided triangles of a mesh and a KD-tree of their centroids."""

    def __init__(self, mesh: trimesh.Trimesh):
        vertices, faces = trimesh.remesh.subdivide_to_size(
            mesh.vertices, mesh.faces, max_edge=DISTANCE_EDGE, max_iter=16
        )
        self.triangles = vertices[faces]
        centroids = self.triangles.mean(axis=1)
        self.reach = float(np.linalg.norm(self.triangles - centroids[:, None], axis=2).max())
        self.tree = cKDTree(centroids)

    def exact(self, points: np.ndarray, bound: np.ndarray) -> np.ndarray:
        """Distances of points (N, 3) given their centroid bounds d_c (N,)."""
        near = np.flatnonzero(bound <= DISTANCE_FAR)
        out = bound.copy()
        if len(near) == 0:
            return out
        lists = self.tree.query_ball_point(points[near], bound[near] + self.reach)
        counts = np.array([len(c) for c in lists])
        candidates = np.concatenate(lists).astype(np.int64)
        query = np.repeat(points[near], counts, axis=0)
        closest = trimesh.triangles.closest_point(self.triangles[candidates], query)
        gap = np.linalg.norm(closest - query, axis=1)
        out[near] = np.minimum.reduceat(gap, np.r_[0, np.cumsum(counts)[:-1]])
        return out


def hausdorff_distance(
    mesh: trimesh.Trimesh,
    parts: Sequence[trimesh.Trimesh],
    n_samples: int = HAUSDORFF_SAMPLES,
    rng: np.random.Generator | None = None,
) -> float:
    """Symmetric Hausdorff distance (m) between the mesh surface and the parts' union surface.

    The union of the parts is built explicitly (union_mesh: manifold3d), which is the
    equivalent of sampling part surfaces and dropping samples inside other parts: the
    union's surface is the part surface that lies inside no other part. Then n_samples
    points are drawn on each surface and the largest nearest-surface distance to the
    other surface is taken, both ways (max_surface_distance: exact up to 6 mm, an upper
    bound beyond). A filled cavity (a closed mug) shows up as a large distance from the
    cavity's walls to the union.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    union = union_mesh(parts)
    a = sample_surface(mesh, n_samples, rng)
    b = sample_surface(union, n_samples, rng)
    return max(max_surface_distance(a, union), max_surface_distance(b, mesh))


def decompose_within(
    mesh: trimesh.Trimesh,
    max_hausdorff: float = MAX_HAUSDORFF,
    thresholds: Sequence[float] = (COACD_THRESHOLD, 0.03, 0.02),
    max_parts: int = COACD_MAX_PARTS,
    seed: int = 0,
) -> tuple[list[trimesh.Trimesh], float]:
    """Parts for a mesh without given convex pieces, and their Hausdorff distance (m).

    Tries the convex hull first (a convex or nearly convex object needs one part), then
    CoACD with decreasing concavity thresholds, until the distance is <= max_hausdorff.
    If none gets there, returns the closest model; the caller reports or rejects it.
    """
    rng = np.random.default_rng(seed)
    best = convex_hull_parts(mesh)
    best_distance = hausdorff_distance(mesh, best, rng=rng)
    for threshold in thresholds:
        if best_distance <= max_hausdorff:
            break
        parts = convex_decomposition(mesh, threshold, max_parts=max_parts, seed=seed)
        distance = hausdorff_distance(mesh, parts, rng=rng)
        if distance < best_distance:
            best, best_distance = parts, distance
    return best, best_distance
