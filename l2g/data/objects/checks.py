"""Mesh checks with errors a user can act on, and the gripper-fit test.

The fit test asks whether the 85 mm parallel-jaw gripper can close across some part of
the object in its resting pose (z up). It casts horizontal lines through the object
(GRASP_DIRECTIONS directions over 180 degrees, a GRASP_SPACING grid across each) and
looks for one solid stretch of a line (from where it enters the surface to where it
leaves) that is between 2 mm and the maximum opening long, with both surface normals
inside the friction cone (|n . d| >= cos(atan(mu))), at least GRASP_MIN_HEIGHT above the
table (the fingers reach about 9 mm below the contact line when the hand comes from
above). That is an antipodal contact pair a horizontal grasp can close on: a cup's
body, a bowl's rim wall, a mug's handle. It ignores whether the fingers collide with
the rest of the object on the way in, so it is a necessary condition, not a guarantee.
Why not the bounding box: a 120 mm bowl has no side under 85 mm, yet its 5 mm wall is
graspable; a 150 mm ball has an 84 mm chord near its top, yet no antipodal pair fits.
"""

from __future__ import annotations

import numpy as np
import trimesh

GRIPPER_MAX_WIDTH = 0.085  # m, maximum opening (REFERENCE.md)
GRIPPER_MIN_WIDTH = 0.002  # m, the fingers close down to 2 mm
FRICTION = 0.5  # object and finger lateral friction
GRASP_DIRECTIONS = 12  # horizontal closing directions over 180 degrees
GRASP_SPACING = 0.004  # m, grid of lines across each direction
GRASP_MIN_HEIGHT = 0.01  # m, lowest contact line above the table
MAX_EXTENT = 1.0  # m: a larger object is most likely in millimetres or centimetres


class MeshError(ValueError):
    """A mesh that cannot be used, with the file (or object id) and the reason."""

    def __init__(self, source: str, reason: str):
        self.source, self.reason = str(source), reason
        super().__init__(f"{self.source}: {reason}")


def validate_mesh(
    mesh: trimesh.Trimesh,
    source: str,
    require_watertight: bool,
    require_graspable: bool = True,
    max_extent: float | None = MAX_EXTENT,
) -> None:
    """Raise MeshError naming `source` if the mesh is empty, has non-finite vertices, is
    not watertight (when required), is implausibly large (max_extent, m: wrong units), or
    has no width the gripper can close across (when require_graspable; see module doc)."""
    if mesh is None or len(mesh.vertices) == 0 or len(mesh.faces) == 0:
        raise MeshError(source, "the mesh is empty (no vertices or no faces)")
    bad = ~np.isfinite(np.asarray(mesh.vertices)).all(axis=1)
    if bad.any():
        raise MeshError(
            source,
            f"{int(bad.sum())} vertices are not finite (NaN or inf), e.g. vertex "
            f"{int(np.flatnonzero(bad)[0])}; fix or re-export the model",
        )
    if mesh.area <= 0:
        raise MeshError(source, "the mesh has zero surface area (all faces degenerate)")
    if require_watertight and not mesh.is_watertight:
        raise MeshError(
            source,
            "the mesh is not watertight (open edges or inconsistent faces); close its holes "
            "(e.g. trimesh.repair.fill_holes, or a remesher) or use it only as a visual mesh",
        )
    extents = np.asarray(mesh.extents)
    if max_extent is not None and extents.max() > max_extent:
        raise MeshError(
            source,
            f"the mesh is {extents.max():.3g} m across (> {max_extent} m): probably not in "
            "metres; give its units or a scale",
        )
    if require_graspable and not graspable_width(mesh):
        raise MeshError(
            source,
            f"too big for the gripper: no horizontal antipodal width <= "
            f"{GRIPPER_MAX_WIDTH * 1000:.0f} mm (extents "
            f"{', '.join(f'{e * 1000:.0f}' for e in extents)} mm); scale it down",
        )


def graspable_width(
    mesh: trimesh.Trimesh,
    max_width: float = GRIPPER_MAX_WIDTH,
    friction: float = FRICTION,
    n_directions: int = GRASP_DIRECTIONS,
    spacing: float = GRASP_SPACING,
) -> bool:
    """Whether a horizontal antipodal contact pair fits the gripper (module doc)."""
    return bool(len(antipodal_widths(mesh, max_width, friction, n_directions, spacing)))


def antipodal_widths(
    mesh: trimesh.Trimesh,
    max_width: float = GRIPPER_MAX_WIDTH,
    friction: float = FRICTION,
    n_directions: int = GRASP_DIRECTIONS,
    spacing: float = GRASP_SPACING,
) -> np.ndarray:
    """Widths (m) of all solid line stretches that pass the fit test (module doc)."""
    lo, hi = mesh.bounds
    centre = (lo + hi) / 2.0
    radius = 0.5 * float(np.linalg.norm(hi[:2] - lo[:2])) + spacing
    u = np.arange(-radius, radius, spacing) + 0.37 * spacing  # off-grid: avoid edges
    z = np.arange(max(lo[2], GRASP_MIN_HEIGHT) + 0.29 * spacing, hi[2], spacing)
    if len(z) == 0:
        return np.zeros(0)
    theta = np.pi * np.arange(n_directions) / n_directions + 0.013
    d = np.column_stack([np.cos(theta), np.sin(theta), np.zeros(n_directions)])
    e = np.column_stack([-np.sin(theta), np.cos(theta), np.zeros(n_directions)])
    uu, zz = np.meshgrid(u, z, indexing="ij")
    start = centre - (radius + 0.01) * d  # (D, 3)
    origins = (
        start[:, None, :]
        + uu.reshape(1, -1, 1) * e[:, None, :]
        + np.column_stack([np.zeros((uu.size, 2)), zz.reshape(-1) - centre[2]])[None]
    ).reshape(-1, 3)
    directions = np.repeat(d, uu.size, axis=0)
    locations, ray, tri = mesh.ray.intersects_location(origins, directions, multiple_hits=True)
    if len(ray) == 0:
        return np.zeros(0)
    t = ((locations - origins[ray]) * directions[ray]).sum(axis=1)
    order = np.lexsort((t, ray))
    ray, t, tri = ray[order], t[order], tri[order]
    # Drop duplicate hits (a line through an edge hits both triangles).
    keep = np.r_[True, (np.diff(ray) != 0) | (np.diff(t) > 1e-7)]
    ray, t, tri = ray[keep], t[keep], tri[keep]
    cos_n = (mesh.face_normals[tri] * directions[ray]).sum(axis=1)
    first = np.r_[0, np.flatnonzero(np.diff(ray)) + 1]
    counts = np.diff(np.r_[first, len(ray)])
    rank = np.arange(len(ray)) - np.repeat(first, counts)
    even_ray = np.repeat(counts % 2 == 0, counts)
    entry = np.flatnonzero(even_ray & (rank % 2 == 0))
    exit_ = entry + 1
    width = t[exit_] - t[entry]
    cone = 1.0 / np.sqrt(1.0 + friction**2)
    ok = (
        (width >= GRIPPER_MIN_WIDTH)
        & (width <= max_width)
        & (cos_n[entry] <= -cone)
        & (cos_n[exit_] >= cone)
    )
    return width[ok]
