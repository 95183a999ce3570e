"""Antipodal grasp candidates on a mesh surface (before simulation labels them).

World frame as in REFERENCE.md: table plane z = 0, z up, metres; angles in radians. A
candidate is a contact pair (c1, c2) and the cosine of a pitch angle about the closing
axis (l2g.grasp: Z = cos * tY + sin * tZ, pitch in [0, pi]; 0 and pi approach
horizontally from either side, pi / 2 from straight above).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import trimesh

from l2g.data.render import RayMeshIntersector, ray_intersector
from l2g.grasp import MAX_WIDTH, canonical_contacts, contacts_to_pose

INSIDE_OFFSET = 1e-5  # m, rays start this far inside the surface, clear of the start face
ANGLE_TOLERANCE = 1e-6  # rad, slack on the friction-cone test so mu = 0 admits exact pairs
TABLE_CONTACT_Z = 0.002  # m: a contact this low is on the face resting on the table, where
# no finger can reach (the same 2 mm that removes the table from the clouds)


def sample_surface(
    mesh: trimesh.Trimesh, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """n area-weighted surface points: (n, 3) points and (n,) face indices, from `rng`."""
    cumulative = np.cumsum(mesh.area_faces)
    faces = np.searchsorted(cumulative, rng.random(n) * cumulative[-1], side="right")
    faces = np.minimum(faces, len(cumulative) - 1)
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    a, b, c = np.moveaxis(mesh.triangles[faces], 1, 0)
    weights = np.stack([1.0 - r1, r1 * (1.0 - r2), r1 * r2], axis=-1)
    points = weights[:, :1] * a + weights[:, 1:2] * b + weights[:, 2:] * c
    return points, faces


def _antipodal_batch(
    mesh: trimesh.Trimesh,
    intersector: RayMeshIntersector,
    plane_offsets: np.ndarray,
    n: int,
    rng: np.random.Generator,
    cos_cone: float,
    min_width: float,
    max_width: float,
    enclosing: bool,
    min_contact_z: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One batch of n surface samples -> accepted (k, 2, 3) contacts and (k, 2, 3) normals."""
    c1, f1 = sample_surface(mesh, n, rng)
    n1 = mesh.face_normals[f1]
    if enclosing:
        # c2 is where the line through c1 along -n1 leaves the object for good: the first
        # hit of a ray cast back from beyond the object; c1 must be outermost on its side.
        clear = ~intersector.intersects_any(c1 + INSIDE_OFFSET * n1, n1)
        origins = c1 - 2.0 * (mesh.scale + max_width) * n1
        directions = n1
    else:
        clear = np.ones(n, dtype=bool)
        origins = c1 - INSIDE_OFFSET * n1
        directions = -n1
    tri = intersector.intersects_first(origins, directions)
    hit = np.flatnonzero((tri >= 0) & clear)
    c1, n1, origins, directions, f2 = c1[hit], n1[hit], origins[hit], directions[hit], tri[hit]
    n2 = mesh.face_normals[f2]
    facing = np.einsum("ij,ij->i", directions, n2)
    # first "leaves the solid" (facing > 0); enclosing "enters it from outside" (< 0)
    ok = facing < 0.0 if enclosing else facing > 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (plane_offsets[f2] - np.einsum("ij,ij->i", n2, origins)) / facing
    ok &= np.isfinite(t)
    c2 = origins + np.where(ok, t, 0.0)[:, None] * directions  # float64 hit on f2's plane
    line = c2 - c1
    width = np.linalg.norm(line, axis=-1)
    u = line / np.maximum(width, 1e-12)[:, None]  # unit c1 -> c2
    ok &= (width > min_width) & (width <= max_width)
    ok &= (c1[:, 2] > min_contact_z) & (c2[:, 2] > min_contact_z)
    ok &= np.einsum("ij,ij->i", u, -n1) >= cos_cone  # c1 -> c2 inside the cone about -n1
    ok &= np.einsum("ij,ij->i", -u, -n2) >= cos_cone  # c2 -> c1 inside the cone about -n2
    contacts = np.stack([c1[ok], c2[ok]], axis=1)
    normals = np.stack([n1[ok], n2[ok]], axis=1)
    return contacts, normals


def sample_antipodal_pairs(
    mesh: trimesh.Trimesh,
    n_pairs: int,
    rng: np.random.Generator,
    mu: float = 0.5,
    max_width: float = MAX_WIDTH,
    min_width: float = 0.002,
    max_tries: int = 10,
    second_contact: str = "first",
    min_contact_z: float = TABLE_CONTACT_Z,
) -> dict[str, np.ndarray]:
    """Up to `n_pairs` antipodal contact pairs on a watertight mesh (world frame, m).

    c1 is an area-weighted surface sample from `rng`, n1 its outward face normal. The
    second contact c2 lies on the line through c1 along the inward normal -n1:
      second_contact="first": where a ray from just inside c1 along -n1 first leaves the
        solid (the opposite surface point; on a hollow object such as a mug, the other
        side of the wall);
      second_contact="enclosing": where that line leaves the object for good (the far
        side of the whole object, as closing jaws meet it), and only for a c1 with
        nothing beyond it along +n1; on convex objects both rules give the same pairs.
    A pair is kept when both contacts hold the line between them inside their friction
    cones (half angle atan(mu): the angle between c1 -> c2 and -n1, and between c2 -> c1
    and -n2), min_width < |c2 - c1| <= max_width and both contacts lie above
    min_contact_z (off the face that rests on the table). As the line runs along -n1, the cone
    at c1 always holds: the friction test bites at c2. Normals are outward face normals.

    Sampling runs in vectorised batches sized from the acceptance rate so far (at most
    10 * n_pairs samples each), for at most `max_tries` batches; an object with few
    antipodal pairs in reach (e.g. wider than the gripper everywhere) yields fewer than
    `n_pairs`, with a warning. Near-duplicate pairs are not removed.

    Returns contacts (P, 2, 3) and normals (P, 2, 3) float64, P <= n_pairs, in sampling
    order (c1 first: not canonical); n_sampled and n_accepted (0-d int64 arrays): surface
    points drawn and pairs accepted among them before truncation to n_pairs, so
    n_accepted / n_sampled is the acceptance rate. (~85 lines, a third of them this
    docstring: the sampling rounds keep their arrays in one scope.)
    """
    if second_contact not in ("first", "enclosing"):
        raise ValueError(f"second_contact = {second_contact!r}: use 'first' or 'enclosing'")
    if not mesh.is_watertight:
        raise ValueError(
            "antipodal sampling needs a watertight mesh (rays from inside must leave it "
            "through the opposite surface); repair it (trimesh.repair.fill_holes, a manifold "
            "boolean union of its parts) or use its convex hull"
        )
    if mu < 0.0:
        raise ValueError(f"friction coefficient mu = {mu} must be >= 0")
    intersector = ray_intersector(mesh)
    plane_offsets = np.einsum("ij,ij->i", mesh.face_normals, mesh.triangles[:, 0])
    cos_cone = math.cos(min(math.atan(mu) + ANGLE_TOLERANCE, math.pi / 2))
    contacts, normals = [np.zeros((0, 2, 3))], [np.zeros((0, 2, 3))]
    found, sampled, rate = 0, 0, 0.5
    for _ in range(max_tries):
        if found >= n_pairs:
            break
        batch = int(min(max(1.2 * (n_pairs - found) / max(rate, 1e-3), 64), 10 * n_pairs))
        c, n = _antipodal_batch(
            mesh,
            intersector,
            plane_offsets,
            batch,
            rng,
            cos_cone,
            min_width,
            max_width,
            enclosing=second_contact == "enclosing",
            min_contact_z=min_contact_z,
        )
        contacts.append(c)
        normals.append(n)
        found += len(c)
        sampled += batch
        rate = found / sampled
    if found < n_pairs:
        warnings.warn(
            f"found {found} of {n_pairs} antipodal pairs after {max_tries} batches "
            f"({sampled} surface samples, acceptance {found / sampled:.4f}); the object may "
            f"be too wide for max_width = {max_width} m or too slippery for mu = {mu}",
            RuntimeWarning,
            stacklevel=2,
        )
    return {
        "contacts": np.concatenate(contacts)[:n_pairs],
        "normals": np.concatenate(normals)[:n_pairs],
        "n_sampled": np.asarray(sampled, dtype=np.int64),
        "n_accepted": np.asarray(found, dtype=np.int64),
    }


def pitch_candidates(
    contacts: np.ndarray,
    n_angles: int,
    rng: np.random.Generator | None = None,
    jitter: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """(P, 2, 3) contact pairs x A pitch angles -> (P*A, 2, 3) canonical contacts, (P*A,) cos.

    Candidate i is pair i // A at angle i % A. Without jitter the pitches are
    linspace(0, pi, A) for every pair (both horizontal approaches and, for odd A, top-down;
    A = 1 gives top-down only). With jitter each pair gets its own offset u ~ U[0, 1) from
    `rng` and pitches (k + u) pi / A, k = 0..A-1: stratified, each uniform over [0, pi).
    """
    if n_angles < 1:
        raise ValueError(f"n_angles = {n_angles} must be >= 1")
    contacts = canonical_contacts(np.asarray(contacts, dtype=np.float64))
    n_pairs = len(contacts)
    if jitter:
        if rng is None:
            raise ValueError("pitch jitter needs a numpy Generator (rng)")
        offsets = rng.random(n_pairs)
        pitch = (np.arange(n_angles)[None, :] + offsets[:, None]) * (np.pi / n_angles)
    elif n_angles == 1:
        pitch = np.full((n_pairs, 1), np.pi / 2)
    else:
        pitch = np.broadcast_to(np.linspace(0.0, np.pi, n_angles), (n_pairs, n_angles))
    return np.repeat(contacts, n_angles, axis=0), np.cos(pitch).reshape(-1)


def annotate_candidates(
    mesh: trimesh.Trimesh,
    n_candidates: int,
    n_angles: int,
    rng: np.random.Generator,
    mu: float = 0.5,
    max_width: float = MAX_WIDTH,
    min_width: float = 0.002,
    jitter: bool = False,
    max_tries: int = 10,
    enclosing_share: float = 0.0,
) -> dict[str, np.ndarray]:
    """About `n_candidates` grasp candidates: ceil(n_candidates / n_angles) antipodal pairs
    times `n_angles` pitches (all P*A kept, so a few more than asked; fewer, with a warning,
    when the object has fewer pairs).

    enclosing_share: the fraction of pairs whose second contact is where the normal line
    leaves the object for good ("enclosing": grasps across a whole mug or bowl) rather than
    the first opposite surface ("first": wall pinches on a hollow object); where the object
    has too few enclosing pairs, first-surface pairs make up the count. On a convex object
    both rules give the same pairs.

    Returns contacts (G, 2, 3) canonical, cos (G,), centres (G, 3), quats_wxyz (G, 4),
    widths (G,), and pair_index (G,) int64 (the pair each candidate came from).
    """
    if not 0.0 <= enclosing_share <= 1.0:
        raise ValueError(f"enclosing_share must be in [0, 1], got {enclosing_share}")
    n_pairs = math.ceil(n_candidates / n_angles)
    groups = []
    n_enclosing = round(n_pairs * enclosing_share)
    # enclosing pairs first; where the object has fewer (a bowl wider than the gripper),
    # first-surface pairs make up the count
    for rule in ("enclosing", "first"):
        n = n_enclosing if rule == "enclosing" else n_pairs - sum(len(g) for g in groups)
        if n <= 0:
            continue
        with warnings.catch_warnings():
            if rule == "enclosing":
                warnings.simplefilter("ignore", RuntimeWarning)
            pairs = sample_antipodal_pairs(
                mesh,
                n,
                rng,
                mu=mu,
                max_width=max_width,
                min_width=min_width,
                max_tries=max_tries,
                second_contact=rule,
            )
        groups.append(pairs["contacts"])
    pairs = np.concatenate(groups) if groups else np.zeros((0, 2, 3))
    contacts, cos = pitch_candidates(pairs, n_angles, rng, jitter=jitter)
    centres, quats_wxyz, widths = contacts_to_pose(contacts, cos)
    return {
        "contacts": contacts,
        "cos": cos,
        "centres": centres,
        "quats_wxyz": quats_wxyz,
        "widths": widths,
        "pair_index": np.repeat(np.arange(len(pairs), dtype=np.int64), n_angles),
    }
