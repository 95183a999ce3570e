"""Differentiable torch versions of the grasp geometry in `l2g.grasp`, batched over leading dims.

The maths is that of `l2g.grasp` (REFERENCE.md, "Grasp representation"): the canonical contact
order with the same tie-break, the authors' 0.001 perturbation of a near-axis-aligned X, then
tY, tZ, Z and Y. The only departure is sqrt(1 - cos^2) taken as sqrt(max(1 - cos^2, 1e-12)),
so the gradient stays finite at cos = +-1 (values move by at most 1e-6).

L2G works in the authors' normalised frame (REFERENCE.md, "Input cleaning"): metres with x and
y divided by 0.11 and z by 0.22, so x, y in [-1, 1] and z in [0, 1] on the cropped cloud. Every
L2G loss lives in that frame, poses included (an anisotropic scaling changes the frame built
from two contacts, so a pose computed here is not the metric pose of the same contacts).
"""

from __future__ import annotations

import torch
from torch import Tensor

from l2g.grasp import NORM_EPS, PERTURB, PERTURB_TOL, TIE_TOL

NORMALISE = (0.11, 0.11, 0.22)  # metres per normalised unit along x, y, z
_SIN2_FLOOR = 1e-12  # 1 - cos^2 floor: a finite gradient of sqrt at cos = +-1


def _scale(like: Tensor) -> Tensor:
    return torch.tensor(NORMALISE, dtype=like.dtype, device=like.device)


def normalise_points(points_m: Tensor) -> Tensor:
    """(..., 3) metres -> (..., 3) the normalised frame (x / 0.11, y / 0.11, z / 0.22)."""
    return points_m / _scale(points_m)


def denormalise_points(points_n: Tensor) -> Tensor:
    """(..., 3) normalised frame -> (..., 3) metres; the inverse of `normalise_points`."""
    return points_n * _scale(points_n)


def _normalize(v: Tensor) -> Tensor:
    """(..., 3) -> (..., 3) unit vectors; norms below NORM_EPS are clamped (zero stays zero)."""
    return v / torch.linalg.vector_norm(v, dim=-1, keepdim=True).clamp_min(NORM_EPS)


def canonical_order_kept_torch(c1: Tensor, c2: Tensor) -> Tensor:
    """(..., 3) contacts -> (...,) bool: the canonical order is (c1, c2), as
    `l2g.grasp.canonical_order_kept`."""
    d = c1 - c2
    tol = TIE_TOL * torch.linalg.vector_norm(d, dim=-1)
    dx, dy, dz = d.unbind(-1)
    keep = torch.where(dz.abs() > tol, dz > 0, torch.where(dx.abs() > tol, dx > 0, dy > 0))
    return keep | (tol == 0)


def canonical_contacts_torch(c1: Tensor, c2: Tensor) -> tuple[Tensor, Tensor]:
    """(..., 3) contacts -> the same pairs in `l2g.grasp.canonical_contacts` order."""
    keep = canonical_order_kept_torch(c1, c2)[..., None]
    return torch.where(keep, c1, c2), torch.where(keep, c2, c1)


def ordered_to_canonical_cos_torch(c1: Tensor, c2: Tensor, cos: Tensor) -> Tensor:
    """`l2g.grasp.ordered_to_canonical_cos` for (..., 3) contacts and (...,) cosines."""
    return torch.where(canonical_order_kept_torch(c1, c2), cos, -cos)


def grasp_frame_torch(c1: Tensor, c2: Tensor, cos: Tensor) -> Tensor:
    """Contacts c1, c2: (..., 3) in any order and pitch cosines cos: (...,) -> rotations
    R = [X Y Z] (columns): (..., 3, 3), as `l2g.grasp.grasp_frame`."""
    a, b = canonical_contacts_torch(c1, c2)
    cos = cos.clamp(-1.0, 1.0)
    x = _normalize(a - b)
    perturb = (x[..., 0] * x[..., 1]).abs() <= PERTURB_TOL
    x = torch.where(perturb[..., None], _normalize(x + PERTURB), x)
    z_world = torch.zeros_like(x)
    z_world[..., 2] = 1.0
    t_y = _normalize(torch.linalg.cross(z_world, x))
    t_z = torch.linalg.cross(x, t_y)
    sin = (1.0 - cos * cos).clamp_min(_SIN2_FLOOR).sqrt()
    z = _normalize(cos[..., None] * t_y + sin[..., None] * t_z)
    y = _normalize(torch.linalg.cross(z, x))
    return torch.stack([x, y, z], dim=-1)


def matrix_to_quat_wxyz_torch(matrix: Tensor) -> Tensor:
    """(..., 3, 3) rotations -> (..., 4) unit quaternions (w, x, y, z), w >= 0; Shepperd's
    method as `l2g.grasp.matrix_to_quat_wxyz` (the divided row's entry is >= 1)."""
    m = matrix
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    ww, xx = 1 + m00 + m11 + m22, 1 + m00 - m11 - m22
    yy, zz = 1 - m00 + m11 - m22, 1 - m00 - m11 + m22
    wx, wy, wz = m21 - m12, m02 - m20, m10 - m01
    xy, xz, yz = m01 + m10, m02 + m20, m12 + m21
    outer = torch.stack(  # (..., 4, 4) = 4 q q^T
        [
            torch.stack([ww, wx, wy, wz], dim=-1),
            torch.stack([wx, xx, xy, xz], dim=-1),
            torch.stack([wy, xy, yy, yz], dim=-1),
            torch.stack([wz, xz, yz, zz], dim=-1),
        ],
        dim=-2,
    )
    best = torch.stack([ww, xx, yy, zz], dim=-1).argmax(dim=-1)
    index = best[..., None, None].expand(*best.shape, 1, 4)
    row = torch.gather(outer, -2, index)[..., 0, :]
    q = row / torch.linalg.vector_norm(row, dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def contacts_to_pose_torch(c1: Tensor, c2: Tensor, cos: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Contacts c1, c2: (..., 3) (any order) and cos: (...,) -> centres (..., 3), quaternions
    (..., 4) (w, x, y, z) with w >= 0 and widths (...,), as `l2g.grasp.contacts_to_pose`."""
    centre = 0.5 * (c1 + c2)
    width = torch.linalg.vector_norm(c1 - c2, dim=-1)
    return centre, matrix_to_quat_wxyz_torch(grasp_frame_torch(c1, c2, cos)), width


def finger_swap_torch(q: Tensor) -> Tensor:
    """(..., 4) wxyz -> the same grasp with the fingers swapped, q (x) (0, 0, 0, 1): half a turn
    about the gripper's Z, as `l2g.grasp.finger_swap` (sign not normalised)."""
    w, x, y, z = q.unbind(-1)
    return torch.stack([-z, y, -x, w], dim=-1)


def symmetric_quat_dots(q1: Tensor, q2: Tensor) -> Tensor:
    """Pairwise |<q1, q2>| (..., A, 4), (..., B, 4) -> (..., A, B), the larger over the two
    finger orders of q2; the rotation angle is 2 arccos of it (`l2g.grasp.rotation_angle`)."""
    return torch.maximum(
        torch.einsum("...aq,...bq->...ab", q1, q2).abs(),
        torch.einsum("...aq,...bq->...ab", q1, finger_swap_torch(q2)).abs(),
    )
