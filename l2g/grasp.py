"""Grasp representation shared by GPNet and L2G (REFERENCE.md, "Grasp representation").

World frame: table plane z = 0, z up. Lengths in metres, angles in radians. Quaternions are
scalar-first (w, x, y, z) everywhere except where pybullet wants (x, y, z, w). Every function
is vectorised over any leading dimensions; shapes are written for G grasps.

A grasp is either (c1, c2, cos) -- two contacts and the cosine of the pitch -- or
(centre, quaternion, width). The gripper frame R = [X Y Z] (columns) is built as in the
authors' code (L2G `getOrientation2`, GPNet test code):

- X = normalize(c1 - c2) = normalize(c1 - centre), the closing direction, with the contacts
  put in canonical order first (below);
- if |X_x * X_y| <= 1e-6, X += 0.001 in each component and is renormalised (the authors' guard
  against a vertical X, for which z_world x X vanishes; it also fires for X along the world x
  or y axis, so an axis-aligned X comes back tilted by about 1e-3 rad);
- tY = normalize(z_world x X), horizontal; tZ = X x tY, with tZ_z >= 0;
- Z = normalize(cos * tY + sqrt(1 - cos^2) * tZ): the pitch is in [0, pi], so Z_z >= 0 and
  the gripper, whose palm sits on +Z, approaches along -Z, never from below the table;
- Y = normalize(Z x X).

A pose whose Z points below the horizon (Z_z < 0) has no (c1, c2, cos) form; `pose_to_contacts`
returns the grasp mirrored to Z_z >= 0 for it.

Canonical contact order (the tie-break). The authors negate X unless X_z > 0, so the pose does
not depend on which contact comes first -- except for an exactly horizontal X (X_z == 0,
common on axis-aligned boxes), which they negate whichever contact is first. Here the order is
decided on d = c1 - c2, which swapping the contacts negates exactly in floating point, so the
result never depends on the input order:

- |d_z| > TIE_TOL * |d|: keep the order iff d_z > 0 (the authors' rule);
- otherwise (horizontal within TIE_TOL = 1e-12 of the unit axis, i.e. rounding noise only):
  keep iff d_x > TIE_TOL * |d|, and if also |d_x| <= TIE_TOL * |d|, keep iff d_y > 0.

Coincident contacts (zero width) keep their order; their X is undefined, and the guard above
turns the zero vector into the arbitrary but valid axis (1, 1, 1) / sqrt(3).
"""

from __future__ import annotations

import numpy as np

MAX_WIDTH = 0.085  # m, the gripper's maximum opening
SIM_OFFSET = 0.015  # m, gripper frame placed this far back along its own +Z for simulation

TIE_TOL = 1e-12  # relative size of a component of the unit closing axis treated as zero
PERTURB_TOL = 1e-6  # authors' threshold on |X_x * X_y| below which X is perturbed
PERTURB = 1e-3  # authors' perturbation added to each component of X
NORM_EPS = 1e-12  # as torch.nn.functional.normalize: a zero vector stays zero
_Z_WORLD = np.array([0.0, 0.0, 1.0])


def _normalize(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3) unit vectors; norms below NORM_EPS are clamped (zero stays zero)."""
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), NORM_EPS)


def _check_contacts(contacts: np.ndarray) -> np.ndarray:
    contacts = np.asarray(contacts, dtype=np.float64)
    if contacts.shape[-2:] != (2, 3):
        raise ValueError(f"contacts must have shape (G, 2, 3), got {contacts.shape}")
    return contacts


def canonical_order_kept(contacts: np.ndarray) -> np.ndarray:
    """(G, 2, 3) contact pairs -> (G,) bool: True where the canonical order is the given one
    (see `canonical_contacts`)."""
    contacts = _check_contacts(contacts)
    d = contacts[..., 0, :] - contacts[..., 1, :]
    tol = TIE_TOL * np.linalg.norm(d, axis=-1)
    dx, dy, dz = np.moveaxis(d, -1, 0)
    z_tie = np.abs(dz) <= tol
    x_tie = np.abs(dx) <= tol
    keep = np.where(~z_tie, dz > 0, np.where(~x_tie, dx > 0, dy > 0))
    keep |= tol == 0  # coincident contacts: nothing to order
    return keep


def canonical_contacts(contacts: np.ndarray) -> np.ndarray:
    """(G, 2, 3) contact pairs -> (G, 2, 3) the same pairs in canonical order.

    The order is kept where X = normalize(c1 - c2) has X_z > 0 and swapped where X_z < 0; a
    horizontal X (|X_z| <= TIE_TOL) is ordered so that X_x > 0, and if also |X_x| <= TIE_TOL,
    so that X_y > 0 (module docstring). The result does not depend on the input order.
    """
    keep = canonical_order_kept(contacts)
    return np.where(keep[..., None, None], contacts, contacts[..., ::-1, :])


def ordered_to_canonical_cos(contacts: np.ndarray, cos: np.ndarray) -> np.ndarray:
    """Pitch cosines relative to the given contact order -> the canonical ones (and back: the
    map is its own inverse). (G, 2, 3), (G,) -> (G,).

    The canonical frame flips X where it swaps the contacts; a flipped X flips tY and keeps
    tZ, so the same approach Z has cos negated. A pitch relative to the order c1 -> c2 (X =
    normalize(c1 - c2) never flipped) is a continuous function of the contacts, which a
    network can regress; the canonical one jumps where X crosses the horizontal.
    """
    return np.where(canonical_order_kept(contacts), cos, -np.asarray(cos))


def _gripper_x(contacts: np.ndarray) -> np.ndarray:
    """(G, 2, 3) canonical contacts -> (G, 3) the authors' X axis (with the 0.001 guard)."""
    x = _normalize(contacts[..., 0, :] - contacts[..., 1, :])
    perturb = np.abs(x[..., 0] * x[..., 1]) <= PERTURB_TOL
    return np.where(perturb[..., None], _normalize(x + PERTURB), x)


def _tangent_y(x: np.ndarray) -> np.ndarray:
    """(G, 3) closing axes -> (G, 3) tY = normalize(z_world x X), horizontal."""
    return _normalize(np.cross(_Z_WORLD, x))


def grasp_frame(contacts: np.ndarray, cos: np.ndarray) -> np.ndarray:
    """Gripper rotations from contact pairs and pitch cosines.

    contacts: (G, 2, 3) in any order; cos: (G,) cosine of the pitch, clipped to [-1, 1]
    (1: Z = tY, horizontal; 0: Z straight up, a top-down grasp; -1: Z = -tY).
    Returns (G, 3, 3) rotation matrices R = [X Y Z] (columns), built as the module docstring.
    """
    contacts = canonical_contacts(contacts)
    cos = np.clip(np.asarray(cos, dtype=np.float64), -1.0, 1.0)
    if cos.shape != contacts.shape[:-2]:
        raise ValueError(f"cos must have shape {contacts.shape[:-2]}, got {cos.shape}")
    x = _gripper_x(contacts)
    t_y = _tangent_y(x)
    t_z = np.cross(x, t_y)
    sin = np.sqrt(1.0 - cos * cos)
    z = _normalize(cos[..., None] * t_y + sin[..., None] * t_z)
    y = _normalize(np.cross(z, x))
    return np.stack([x, y, z], axis=-1)


def approach_cos(contacts: np.ndarray, approach_z: np.ndarray) -> np.ndarray:
    """The dataset cos of annotated grasps: Z . tY with X from the canonical contacts.

    contacts: (G, 2, 3) in any order; approach_z: (G, 3) the gripper Z axes. X (with the
    0.001 guard) and tY are those of `grasp_frame`, so `grasp_frame(contacts, cos)` gives
    back Z whenever Z is orthogonal to that X and Z_z >= 0. A Z not exactly orthogonal to X
    is first projected onto the plane orthogonal to X and normalised; a Z along X has no
    pitch and gets cos = 0. Returns (G,) in [-1, 1].

    The released `_cos.npy` files came from GPNet's `getCosAngle`, whose guard adds 0.001 to
    X_x only (and tests < 1e-6); it agrees with this one except on guarded, axis-aligned X,
    where the two differ at the 1e-3 level.
    """
    contacts = canonical_contacts(contacts)
    z = np.asarray(approach_z, dtype=np.float64)
    x = _gripper_x(contacts)
    z = _normalize(z - np.sum(z * x, axis=-1, keepdims=True) * x)
    return np.clip(np.sum(z * _tangent_y(x), axis=-1), -1.0, 1.0)


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (w, x, y, z) -> (..., 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    # fmt: off
    r = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    # fmt: on
    return r.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat_wxyz(matrix: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions (w, x, y, z) with w >= 0.

    Shepperd's method: of the four entries of 4 q q^T that are read off R's diagonal, the
    largest (>= 1) picks the row of 4 q q^T that is divided out, so no division is ever
    ill-conditioned. A half turn (w = 0) keeps whichever sign that row gives.
    """
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"matrix must have shape (..., 3, 3), got {m.shape}")
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    ww, xx = 1 + m00 + m11 + m22, 1 + m00 - m11 - m22
    yy, zz = 1 - m00 + m11 - m22, 1 - m00 - m11 + m22
    wx, wy, wz = m21 - m12, m02 - m20, m10 - m01
    xy, xz, yz = m01 + m10, m02 + m20, m12 + m21
    outer = np.stack(  # (..., 4, 4) = 4 q q^T
        [
            np.stack([ww, wx, wy, wz], axis=-1),
            np.stack([wx, xx, xy, xz], axis=-1),
            np.stack([wy, xy, yy, yz], axis=-1),
            np.stack([wz, xz, yz, zz], axis=-1),
        ],
        axis=-2,
    )
    best = np.argmax(np.stack([ww, xx, yy, zz], axis=-1), axis=-1)
    row = np.take_along_axis(outer, best[..., None, None], axis=-2)[..., 0, :]
    q = row / np.linalg.norm(row, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quat_wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """(..., 4) (w, x, y, z) -> (..., 4) (x, y, z, w), pybullet's order."""
    return np.asarray(q)[..., [1, 2, 3, 0]]


def quat_xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    """(..., 4) (x, y, z, w), pybullet's order -> (..., 4) (w, x, y, z)."""
    return np.asarray(q)[..., [3, 0, 1, 2]]


def contacts_to_pose(
    contacts: np.ndarray, cos: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(G, 2, 3) contacts (any order) and (G,) pitch cosines -> centres (G, 3), quaternions
    (G, 4) (w, x, y, z) with w >= 0, widths (G,); centre = (c1 + c2) / 2, width = |c1 - c2|."""
    contacts = _check_contacts(contacts)
    centres = contacts.mean(axis=-2)
    widths = np.linalg.norm(contacts[..., 0, :] - contacts[..., 1, :], axis=-1)
    return centres, matrix_to_quat_wxyz(grasp_frame(contacts, cos)), widths


def pose_to_contacts(
    centres: np.ndarray, quats_wxyz: np.ndarray, widths: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of `contacts_to_pose`: centres (G, 3), quaternions (G, 4) (w, x, y, z) and
    widths (G,) -> contacts (G, 2, 3) in canonical order and cos (G,).

    c1, c2 = centre +- width / 2 * X with X the pose's first column; cos = `approach_cos`.
    Where X needed the authors' 0.001 guard (axis-aligned closing directions) the pose came
    with the perturbed X, so contacts come back within about width * 1e-3 of the originals;
    elsewhere the round trip is exact to rounding. A pose with X_z < 0 comes back as its
    finger-swapped twin (same grasp), one with Z_z < 0 mirrored to Z_z >= 0.
    """
    centres = np.asarray(centres, dtype=np.float64)
    widths = np.asarray(widths, dtype=np.float64)
    rot = quat_wxyz_to_matrix(quats_wxyz)
    half = 0.5 * widths[..., None] * rot[..., :, 0]
    contacts = canonical_contacts(np.stack([centres + half, centres - half], axis=-2))
    return contacts, approach_cos(contacts, rot[..., :, 2])


def finger_swap(quats_wxyz: np.ndarray) -> np.ndarray:
    """(..., 4) -> (..., 4): the same grasp with the fingers swapped, q (x) (0, 0, 0, 1).

    That is a half turn about the gripper's own Z (X -> -X, Y -> -Y, Z kept); w >= 0.
    """
    w, x, y, z = np.moveaxis(np.asarray(quats_wxyz, dtype=np.float64), -1, 0)
    q = np.stack([-z, y, -x, w], axis=-1)
    return np.where(q[..., :1] < 0, -q, q)


def rotation_angle(q1: np.ndarray, q2: np.ndarray, symmetric: bool = True) -> np.ndarray:
    """Rotation angle between (..., 4) quaternions (w, x, y, z), broadcast -> (...,) radians.

    2 * arccos(min(1, |<q1, q2>|)) as the authors' evaluator (q and -q are the same
    rotation). symmetric=True takes the smaller angle over q2 and `finger_swap(q2)`, so the
    two finger orders of a grasp count as one; symmetric=False is the authors' variant.
    Pairwise angles: rotation_angle(q1[:, None], q2[None, :]) -> (A, B).
    """
    q1 = np.asarray(q1, dtype=np.float64)
    q2 = np.asarray(q2, dtype=np.float64)
    q1 = q1 / np.linalg.norm(q1, axis=-1, keepdims=True)
    q2 = q2 / np.linalg.norm(q2, axis=-1, keepdims=True)
    dot = np.abs(np.sum(q1 * q2, axis=-1))
    if symmetric:
        dot = np.maximum(dot, np.abs(np.sum(q1 * finger_swap(q2), axis=-1)))
    return 2.0 * np.arccos(np.minimum(1.0, dot))


def centre_distance(c1: np.ndarray, c2: np.ndarray) -> np.ndarray:
    """Euclidean distance between (..., 3) grasp centres, broadcast -> (...,) metres.

    Pairwise distances: centre_distance(c1[:, None], c2[None, :]) -> (A, B).
    """
    diff = np.asarray(c1, dtype=np.float64) - np.asarray(c2, dtype=np.float64)
    return np.linalg.norm(diff, axis=-1)


def sim_gripper_pose(centres: np.ndarray, quats_wxyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gripper base poses for the simulator: (G,3) positions and (G,4) pybullet (x,y,z,w).

    The base frame sits SIM_OFFSET back along the gripper's own +Z (toward the palm).
    """
    centres = np.asarray(centres, dtype=np.float64)
    quats_wxyz = np.asarray(quats_wxyz, dtype=np.float64)
    z_axis = quat_wxyz_to_matrix(quats_wxyz)[..., :, 2]
    positions = centres + SIM_OFFSET * z_axis
    return positions, quat_wxyz_to_xyzw(quats_wxyz)


def top_count(n: int, k: float) -> int:
    """Number of grasps in the top k% of n ranked ones: max(1, int(k / 100 * n)), 0 when n == 0
    (the rule-based evaluator's rounding, REFERENCE.md; used for every top-k% metric here)."""
    return max(1, int(k / 100 * n)) if n > 0 else 0
