"""The geometry the procedural generators build from, each piece with its convex collision
parts made by construction: solids of revolution cut into profile bands (one convex hull per
band whose 2D profile, hull-filled, stays within PROFILE_TOL), thin-walled rings cut into
angular wedges of those bands (a chord sags by at most ANGULAR_TOL), shells between an
outer and an inner profile, tubes along a path (handles), bevelled boxes, prisms of an
outline (slots, plates)."""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

from l2g.data.objects.collision import convex_hull

PROFILE_POINTS = 24  # samples along each curved profile segment
N_THETA = 32  # angular segments of every solid of revolution (a 74 mm radius sags 0.36 mm)
PROFILE_TOL = 0.0005  # m: how far a part's 2D profile hull may reach outside the profile
ANGULAR_TOL = 0.0015  # m: sag allowed where a wedge's hull replaces an inner arc by a chord
EXCESS_STEP = 0.0003  # m: sampling step along profile hulls when measuring their excess


def revolve(profile: np.ndarray, n_theta: int = N_THETA) -> trimesh.Trimesh:
    """Watertight solid of revolution about z of a closed profile loop (P, 2) of (r, z).

    Points with r = 0 become single vertices on the axis; the loop may run along the
    axis (those edges make no faces). Vertex j of every ring is at angle 2 pi j / n_theta.
    """
    loop = _clean_loop(np.asarray(profile, dtype=np.float64))
    on_axis = loop[:, 0] <= 1e-12
    theta = 2.0 * np.pi * np.arange(n_theta) / n_theta
    cos, sin = np.cos(theta), np.sin(theta)
    vertices, rings = [], []
    count = 0
    for (r, z), pole in zip(loop, on_axis, strict=True):
        if pole:
            vertices.append([[0.0, 0.0, z]])
            rings.append(np.full(n_theta, count))
            count += 1
        else:
            vertices.append(np.column_stack([r * cos, r * sin, np.full(n_theta, z)]))
            rings.append(count + np.arange(n_theta))
            count += n_theta
    faces = []
    for k in range(len(loop)):
        k1 = (k + 1) % len(loop)
        if on_axis[k] and on_axis[k1]:
            continue
        a, b = rings[k], rings[k1]
        c, d = np.roll(b, -1), np.roll(a, -1)
        if not on_axis[k1]:
            faces.append(np.column_stack([a, b, c]))
        if not on_axis[k]:
            faces.append(np.column_stack([a, c, d]))
    mesh = trimesh.Trimesh(np.vstack(vertices), np.vstack(faces), process=False)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _clean_loop(loop: np.ndarray) -> np.ndarray:
    """Drop repeated points and axis points between two axis neighbours (cyclic)."""
    keep = np.linalg.norm(loop - np.roll(loop, 1, axis=0), axis=1) > 1e-10
    loop = loop[keep]
    axis = loop[:, 0] <= 1e-12
    interior = axis & np.roll(axis, 1) & np.roll(axis, -1)
    return loop[~interior]


def revolved_parts(
    outer: np.ndarray,
    inner: np.ndarray,
    n_theta: int = N_THETA,
    profile_tol: float = PROFILE_TOL,
    angular_tol: float = ANGULAR_TOL,
) -> list[trimesh.Trimesh]:
    """Convex parts of the solid of revolution between paired profile chains (M, 2).

    Level k pairs outer[k] with inner[k] (the axis, r = 0, for a solid); segment k is the
    quad between levels k and k + 1. Consecutive segments are merged greedily into a
    piece while the piece stays convex within profile_tol:
    - a "core" piece (revolved whole: one part) when the hull of its profile and its
      mirror image about the axis adds at most profile_tol; pieces that touch the axis
      must be core;
    - else a "ring" piece (a wall), cut into angular wedges; the wedge count is the
      smallest (>= 8, dividing n_theta) whose chord sag on the inner radius is
      <= angular_tol.
    Parts are hulls of the mesh's own vertices (same angles as revolve()).
    """
    outer, inner = np.asarray(outer, np.float64), np.asarray(inner, np.float64)
    theta = 2.0 * np.pi * np.arange(n_theta + 1) / n_theta
    parts = []
    a, m = 0, len(outer)
    while a < m - 1:
        kind = _piece_kind(outer, inner, a, a + 1, profile_tol)
        if kind is None:
            kind = "core" if np.any(inner[a : a + 2, 0] <= 1e-12) else "ring"
        b = a + 1
        while b < m - 1 and _piece_kind(outer, inner, a, b + 1, profile_tol) == kind:
            b += 1
        section = np.vstack([outer[a : b + 1], inner[a : b + 1]])
        if kind == "core":
            parts.append(convex_hull(_spin(section, theta[:-1])))
        else:
            r_in = float(inner[a : b + 1, 0].max())
            wedges = _wedge_count(r_in, n_theta, angular_tol)
            step = n_theta // wedges
            for w in range(wedges):
                parts.append(convex_hull(_spin(section, theta[w * step : (w + 1) * step + 1])))
        a = b
    return parts


def _piece_kind(outer, inner, a, b, tol) -> str | None:
    loop = np.vstack([outer[a : b + 1], inner[a : b + 1][::-1]])
    if hull_excess(loop, mirror=True) <= tol:
        return "core"
    if np.any(inner[a : b + 1, 0] <= 1e-12):
        return None
    return "ring" if hull_excess(loop) <= tol else None


def _wedge_count(r_in: float, n_theta: int, tol: float) -> int:
    for wedges in (8, 12, 16, 24, 32, 48, 64):
        if n_theta % wedges == 0 and r_in * (1.0 - np.cos(np.pi / wedges)) <= tol:
            return wedges
    return n_theta


def hull_excess(loop: np.ndarray, mirror: bool = False) -> float:
    """How far (m) the 2D convex hull of a polygon region reaches outside it.

    loop: (P, 2) polygon; with mirror, the region is the polygon and its mirror image
    about x = 0 (the cross-section of a solid of revolution, whose 3D hull is the
    revolved 2D hull of that). The hull's outline is sampled every EXCESS_STEP and the
    largest distance from a sample to the region is returned (0 for a convex region).
    """
    loop = np.asarray(loop, dtype=np.float64)
    points = np.vstack([loop, loop * [-1.0, 1.0]]) if mirror else loop
    try:
        corners = points[ConvexHull(points).vertices]
    except QhullError:
        return 0.0
    ends = np.roll(corners, -1, axis=0)
    counts = np.clip(np.ceil(np.linalg.norm(ends - corners, axis=1) / EXCESS_STEP), 1, 400)
    t = np.concatenate([np.arange(c) / c for c in counts.astype(int)])
    start = np.repeat(corners, counts.astype(int), axis=0)
    samples = start + t[:, None] * (np.repeat(ends, counts.astype(int), axis=0) - start)
    if mirror:
        samples[:, 0] = np.abs(samples[:, 0])
    return float(_region_distance(samples, loop).max())


def _region_distance(points: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """(N,) distance from 2D points to the region inside a polygon loop (0 inside)."""
    a, b = loop, np.roll(loop, -1, axis=0)
    ab = b - a
    rel = points[:, None, :] - a[None]
    t = np.clip((rel * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-30), 0.0, 1.0)
    dist = np.linalg.norm(rel - t[..., None] * ab, axis=-1).min(axis=1)
    y = points[:, None, 1]
    crosses = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    x_at = a[None, :, 0] + (y - a[None, :, 1]) * ab[None, :, 0] / np.where(
        ab[None, :, 1] == 0, 1e-30, ab[None, :, 1]
    )
    inside = (crosses & (points[:, None, 0] < x_at)).sum(axis=1) % 2 == 1
    return np.where(inside, 0.0, dist)


def _spin(section: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """3D points of profile points (P, 2) at angles (T,): (P * T, 3), axis points once."""
    r, z = section[:, 0], section[:, 1]
    pts = np.stack(
        [
            r[:, None] * np.cos(theta),
            r[:, None] * np.sin(theta),
            np.repeat(z[:, None], len(theta), 1),
        ],
        axis=-1,
    ).reshape(-1, 3)
    return np.unique(np.round(pts, 12), axis=0)


def _axis_pairs(outer: np.ndarray) -> np.ndarray:
    """The axis points (0, z) paired with an outer chain: the inner chain of a solid."""
    return np.column_stack([np.zeros(len(outer)), outer[:, 1]])


def solid_of_revolution(outer: np.ndarray) -> tuple[trimesh.Trimesh, list[trimesh.Trimesh]]:
    """Mesh and convex parts of the solid swept by an outer profile chain (M, 2) (r, z)."""
    axis = _axis_pairs(outer)
    return revolve(np.vstack([outer, axis[::-1]])), revolved_parts(outer, axis)


def ease(n: int) -> np.ndarray:
    """n parameters in [0, 1], denser near both ends (where profile curvature is high)."""
    return 0.5 - 0.5 * np.cos(np.pi * np.linspace(0.0, 1.0, n))


def superellipse(n: int, exponent: float) -> tuple[np.ndarray, np.ndarray]:
    """Quarter superellipse from (0, 0) (horizontal tangent) to (1, 1) (vertical tangent)."""
    phi = 0.5 * np.pi * ease(n)
    s = np.sin(phi) ** (2.0 / exponent)
    c = 1.0 - np.cos(phi) ** (2.0 / exponent)
    return s, c


def shell_chains(
    r_foot: float,
    reach: float,
    height: float,
    exponent: float,
    wall: float,
    bottom: float,
    taper: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Paired outer/inner chains of an open shell (bowl, cup) with a flat foot.

    Outer wall: a quarter superellipse from the foot (r_foot, 0) to the rim (r_foot +
    reach + taper, height); the inner wall is the same curve with reach - wall and
    height - bottom, from (r_foot, bottom): the wall is `wall` thick at the rim
    (horizontally) and `bottom` thick at the foot (vertically), a little thinner (>= ~0.7x)
    where it runs diagonally. taper adds a linear widening with height (mugs).
    """
    s, c = superellipse(PROFILE_POINTS, exponent)
    outer = np.column_stack([r_foot + reach * s + taper * c, height * c])
    inner = np.column_stack(
        [r_foot + (reach - wall) * s + taper * c, bottom + (height - bottom) * c]
    )
    return (
        np.vstack([[0.0, 0.0], outer]),
        np.vstack([[0.0, bottom], inner]),
    )


def shell_mesh(outer: np.ndarray, inner: np.ndarray) -> trimesh.Trimesh:
    return revolve(np.vstack([outer, inner[::-1]]))


def tube(path: np.ndarray, half_w: float, half_t: float, sections: int = 12):
    """A capped tube of elliptical section along a planar (x-z) path (P, 3), and its
    convex parts: runs of path segments whose hull bulges by at most PROFILE_TOL."""
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.column_stack([-tangent[:, 2], np.zeros(len(path)), tangent[:, 0]])
    binormal = np.array([0.0, 1.0, 0.0])
    a = 2.0 * np.pi * np.arange(sections) / sections
    rings = (
        path[:, None, :]
        + half_t * np.cos(a)[None, :, None] * normal[:, None, :]
        + half_w * np.sin(a)[None, :, None] * binormal
    )
    n = len(path)
    vertices = np.vstack([rings.reshape(-1, 3), path[0], path[-1]])
    idx = np.arange(n * sections).reshape(n, sections)
    nxt = np.roll(idx, -1, axis=1)
    faces = [
        np.column_stack([idx[:-1].ravel(), idx[1:].ravel(), nxt[1:].ravel()]),
        np.column_stack([idx[:-1].ravel(), nxt[1:].ravel(), nxt[:-1].ravel()]),
        np.column_stack([np.full(sections, n * sections), idx[0], nxt[0]]),
        np.column_stack([np.full(sections, n * sections + 1), nxt[-1], idx[-1]]),
    ]
    tube = trimesh.Trimesh(vertices, np.vstack(faces), process=False)
    if tube.volume < 0:
        tube.invert()
    # The bend's inner side, in the path's plane, decides how far a run's hull bulges.
    inner_edge = (path - half_t * normal)[:, [0, 2]]
    outer_edge = (path + half_t * normal)[:, [0, 2]]
    parts, start = [], 0
    while start < n - 1:
        end = start + 1
        while end < n - 1:
            run = slice(start, end + 2)
            if hull_excess(np.vstack([outer_edge[run], inner_edge[run][::-1]])) > PROFILE_TOL:
                break
            end += 1
        parts.append(convex_hull(rings[start : end + 1].reshape(-1, 3)))
        start = end
    return tube, parts


def bevelled_box(a: float, b: float, c: float, e: float) -> np.ndarray:
    """Corner points of an a x b x c box on z = 0 with all edges chamfered by e."""
    boxes = [
        (a / 2, b / 2 - e, 0.0 + e, c - e),
        (a / 2 - e, b / 2, 0.0 + e, c - e),
        (a / 2 - e, b / 2 - e, 0.0, c),
    ]
    return np.vstack([box_corners(x, y, z0, z1) for x, y, z0, z1 in boxes])


def box_corners(hx: float, hy: float, z0: float, z1: float, x0: float = 0.0) -> np.ndarray:
    s = np.array([[i, j] for i in (-1, 1) for j in (-1, 1)], dtype=np.float64)
    xy = s * [hx, hy] + [x0, 0.0]
    return np.vstack([np.column_stack([xy, np.full(4, z0)]), np.column_stack([xy, np.full(4, z1)])])


def slot_outline(shape: str, length: float, width: float) -> np.ndarray:
    """Counter-clockwise convex outline (P, 2) of the slot, long along y, centred."""
    if shape == "rect":
        hx, hy = width / 2.0, length / 2.0
        return np.array([[hx, -hy], [hx, hy], [-hx, hy], [-hx, -hy]])
    if shape == "ellipse":
        a = 2.0 * np.pi * np.arange(20) / 20
        return np.column_stack([width / 2.0 * np.cos(a), length / 2.0 * np.sin(a)])
    r, straight = width / 2.0, (length - width) / 2.0
    a = np.linspace(0.0, np.pi, 9)
    top = np.column_stack([r * np.cos(a), straight + r * np.sin(a)])
    return np.vstack([top, -top])


def prism(outline: np.ndarray, z0: float, z1: float) -> np.ndarray:
    n = len(outline)
    return np.vstack(
        [np.column_stack([outline, np.full(n, z0)]), np.column_stack([outline, np.full(n, z1)])]
    )


def plate_sectors(hole: np.ndarray, hx: float, hy: float) -> list[np.ndarray]:
    """Convex pieces of the rectangle [-hx, hx] x [-hy, hy] minus a convex hole around the
    origin: one sector per hole edge, bounded by the rays through its ends; runs of
    sectors are merged while their hull reaches at most PROFILE_TOL into the hole."""

    def to_rim(p):
        return p * min(hx / max(abs(p[0]), 1e-12), hy / max(abs(p[1]), 1e-12))

    corners = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    corner_angle = np.arctan2(corners[:, 1], corners[:, 0]) % (2 * np.pi)
    n = len(hole)

    def sector(i, j):
        """Outline (ccw) of the piece spanning hole edges i .. j - 1 (cyclic)."""
        inner = hole[[(i + k) % n for k in range(j - i + 1)]]
        a0 = np.arctan2(inner[0, 1], inner[0, 0]) % (2 * np.pi)
        sweep = (np.arctan2(inner[-1, 1], inner[-1, 0]) - a0) % (2 * np.pi)
        offset = (corner_angle - a0) % (2 * np.pi)
        inside = np.flatnonzero(offset < sweep)
        rim = corners[inside[np.argsort(-offset[inside])]]
        return np.vstack([inner, to_rim(inner[-1]), rim, to_rim(inner[0])])

    pieces, i = [], 0
    while i < n:
        j = i + 1
        while j < n and hull_excess(sector(i, j + 1)) <= PROFILE_TOL:
            j += 1
        pieces.append(sector(i, j))
        i = j
    return pieces


def rest_on_origin(mesh: trimesh.Trimesh, parts: list[trimesh.Trimesh]):
    """Translate mesh and parts: bounding-box centre at x, y = 0, bottom at z = 0."""
    lo, hi = mesh.bounds
    shift = -np.array([(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, lo[2]])
    mesh = trimesh.Trimesh(mesh.vertices + shift, mesh.faces, process=False)
    moved = [trimesh.Trimesh(p.vertices + shift, p.faces, process=False) for p in parts]
    return mesh, moved
