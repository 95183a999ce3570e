"""GPNet's grasp proposals (REFERENCE.md, "GPNet details (code)"), in metres, table frame.

GPNet proposes a grasp for each pair of a cloud point (the contact) and a cell of a fixed
grid whose centre lies near it: the grasp's centre is the cell centre moved by a regressed
offset, its second contact the contact mirrored through that centre, its pitch a regressed
cosine (relative to the order contact -> second contact, as L2G's regressor; see
`l2g.grasp.ordered_to_canonical_cos`).

- Grid: 10 x 10 x 10 cells over a 22 cm cube (22 mm spacing): x, y in +-0.099 m, z in
  [0.011, 0.209] m; a cell's radius is 0.022 * sqrt(3).
- Cells: at training those inside the object mesh's bounding box (an axis shorter than one
  cell padded to one cell), more than 400 -> 400 drawn at random, otherwise 50 cells outside
  the box added; at test those inside the cloud's bounding box (padded the same way), at most
  400 drawn at random. Seeded by the caller's generator.
- Proposals: every (cloud point, cell) pair closer than 0.075 m, none dropped; a cap is the
  caller's parameter (`cap_proposals`), reported by it.
- Local region of a proposal (contact c, cell g): the first 100 cloud points p (in cloud
  order) with |p - c| (1 + |cos angle(c - g, p - c)|) < 0.011 m.
- Labels: a proposal is positive when g lies within the cell radius of the centre of a
  positive annotated grasp whose first contact is c (within the visibility distance, 3.5 mm);
  its offset target is (g - centre) / radius for the nearest such centre, its angle targets
  the cosines of every positive pitch of that contact pair (the loss takes the minimum).
- NMS at inference: greedily by score, a grasp suppresses the lower-scored ones whose centre
  is within 0.04 m and whose rotation is within 60 degrees (both finger orders).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from l2g.models.geometry import symmetric_quat_dots

CELLS = 10  # per axis
SPACING = 0.022  # m between cell centres
GRID_LOW = np.array([-0.099, -0.099, 0.011])  # m, the first cell's centre
CELL_RADIUS = SPACING * math.sqrt(3.0)  # m
PROPOSAL_DISTANCE = 0.075  # m: a cell is proposed for a contact closer than this
LOCAL_POINTS = 100  # points in a proposal's local region
LOCAL_DISTANCE = 0.011  # m: the region's direction-weighted distance bound
TRAIN_CELLS = 400  # at most this many cells inside the mesh's box at training
TRAIN_OUTSIDE = 50  # cells outside the box added when fewer are inside
TEST_CELLS = 400  # at most this many cells inside the cloud's box at test
NMS_DISTANCE = 0.04  # m
NMS_ANGLE = math.radians(60.0)


def grid_centres() -> np.ndarray:
    """(1000, 3) the cell centres in metres, x fastest."""
    axis = np.arange(CELLS) * SPACING
    z, y, x = np.meshgrid(axis, axis, axis, indexing="ij")
    return np.stack([x, y, z], axis=-1).reshape(-1, 3) + GRID_LOW


def cells_in_box(low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Indices into `grid_centres()` of the cells whose centre lies in the box [low, high]
    (metres); an axis shorter than one cell is padded symmetrically to one cell, so that a
    thin object still has a layer of cells."""
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    pad = np.maximum(0.0, SPACING - (high - low)) / 2.0
    low, high = low - pad, high + pad
    centres = grid_centres()
    inside = np.all((centres >= low - 1e-12) & (centres <= high + 1e-12), axis=1)
    return np.flatnonzero(inside)


def training_cells(
    mesh_low: np.ndarray, mesh_high: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """Sorted cell indices for one training cloud: the cells in the mesh's bounding box, more
    than TRAIN_CELLS -> TRAIN_CELLS drawn, otherwise TRAIN_OUTSIDE outside cells added."""
    inside = cells_in_box(mesh_low, mesh_high)
    if len(inside) > TRAIN_CELLS:
        return np.sort(rng.choice(inside, TRAIN_CELLS, replace=False))
    outside = np.setdiff1d(np.arange(CELLS**3), inside)
    extra = rng.choice(outside, min(TRAIN_OUTSIDE, len(outside)), replace=False)
    return np.sort(np.concatenate([inside, extra]))


def test_cells(cloud: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Sorted cell indices for one test cloud (P, 3): the cells in its bounding box, at most
    TEST_CELLS drawn at random."""
    inside = cells_in_box(cloud.min(axis=0), cloud.max(axis=0))
    if len(inside) > TEST_CELLS:
        inside = np.sort(rng.choice(inside, TEST_CELLS, replace=False))
    return inside


@dataclass
class Proposals:
    """The (contact, cell) pairs of one cloud. contact: (P,) long indices into the cloud;
    cell: (P,) long indices into `grid_centres()`; centre: (P, 3) the cells' centres (m)."""

    contact: Tensor
    cell: Tensor
    centre: Tensor

    def __len__(self) -> int:
        return int(self.contact.shape[0])

    def subset(self, keep: Tensor) -> Proposals:
        return Proposals(self.contact[keep], self.cell[keep], self.centre[keep])


def make_proposals(
    cloud: Tensor, cells: Tensor, max_distance: float = PROPOSAL_DISTANCE
) -> Proposals:
    """Every (point, cell) pair of cloud (N, 3) and the cells (C,) long closer than
    max_distance, ordered by point then cell. Nothing is dropped."""
    grid = torch.as_tensor(grid_centres(), dtype=cloud.dtype, device=cloud.device)[cells]
    near = torch.cdist(cloud, grid) < max_distance  # (N, C)
    point, cell = near.nonzero(as_tuple=True)
    return Proposals(point, cells[cell], grid[cell])


def cap_proposals(proposals: Proposals, cap: int, generator: torch.Generator) -> Proposals:
    """At most `cap` proposals drawn uniformly (order kept); cap <= 0 keeps all."""
    if cap <= 0 or len(proposals) <= cap:
        return proposals
    keep = torch.randperm(len(proposals), generator=generator)[:cap].sort().values
    return proposals.subset(keep.to(proposals.contact.device))


def local_regions(
    cloud: Tensor,
    proposals: Proposals,
    k: int = LOCAL_POINTS,
    max_distance: float = LOCAL_DISTANCE,
    chunk: int = 4096,
) -> tuple[Tensor, Tensor]:
    """The local region of every proposal: (P, k) long indices into cloud (N, 3) of the first
    k points (in cloud order) with |p - c| (1 + |cos angle(c - g, p - c)|) < max_distance, and
    (P, k) bool which of them are real (a region may hold fewer than k points; the contact
    itself, at distance 0, always belongs). Only points within max_distance of the contact
    can qualify, so each contact's ball is found once and shared by its cells."""
    n = cloud.shape[0]
    ball = torch.cdist(cloud, cloud) < max_distance  # (N, N): candidates per contact
    width = int(ball.sum(1).max().item())
    # each contact's candidate points in cloud order, padded with n
    order = torch.where(ball, torch.arange(n, device=cloud.device), n).sort(dim=1).values
    candidates = order[:, :width]  # (N, W)
    padded = torch.cat([cloud, cloud.new_zeros(1, 3)])
    index_out, valid_out = [], []
    for start in range(0, len(proposals), chunk):
        c_idx = proposals.contact[start : start + chunk]
        cand = candidates[c_idx]  # (p, W)
        c = cloud[c_idx][:, None]  # (p, 1, 3)
        g = proposals.centre[start : start + chunk][:, None]
        d = padded[cand] - c  # (p, W, 3)
        dist = torch.linalg.vector_norm(d, dim=-1)
        axis = c - g
        cos = (d * axis).sum(-1) / (dist * torch.linalg.vector_norm(axis, dim=-1)).clamp_min(1e-12)
        ok = (cand < n) & (dist * (1.0 + cos.abs()) < max_distance)
        rank = ok.cumsum(1) - 1
        take = ok & (rank < k)
        index = torch.zeros(len(c_idx), k, dtype=torch.long, device=cloud.device)
        valid = torch.zeros(len(c_idx), k, dtype=torch.bool, device=cloud.device)
        rows = take.nonzero(as_tuple=True)
        index[rows[0], rank[rows]] = cand[rows]
        valid[rows[0], rank[rows]] = True
        index = torch.where(valid, index, c_idx[:, None])  # padding: the contact itself
        index_out.append(index)
        valid_out.append(valid)
    if not index_out:
        empty = torch.zeros(0, k, dtype=torch.long, device=cloud.device)
        return empty, empty.bool()
    return torch.cat(index_out), torch.cat(valid_out)


@dataclass
class ProposalTargets:
    """Labels of P proposals: positive (P,) bool; offset (P, 3) (g - centre) / radius of the
    nearest matching positive (zero where negative); cos (P, A) the order-relative cosines of
    every positive pitch of that contact pair, cos_mask (P, A) which are real."""

    positive: Tensor
    offset: Tensor
    cos: Tensor
    cos_mask: Tensor


def proposal_targets(
    cloud: Tensor,
    proposals: Proposals,
    pos_c1: Tensor,
    pos_c2: Tensor,
    pos_cos: Tensor,
    visible: float = 0.0035,
    radius: float = CELL_RADIUS,
    max_angles: int = 9,
) -> ProposalTargets:
    """Labels and targets of the proposals of cloud (N, 3) from the positive annotations
    pos_c1, pos_c2 (Q, 3), pos_cos (Q,) (order-relative cosines; pass both contact orders,
    the second with the cosine negated). Metres."""
    contact = cloud[proposals.contact]  # (P, 3)
    centre = 0.5 * (pos_c1 + pos_c2)  # (Q, 3)
    at_contact = torch.cdist(contact, pos_c1) <= visible  # (P, Q)
    gap = torch.cdist(proposals.centre, centre)  # (P, Q)
    match = at_contact & (gap <= radius)
    positive = match.any(1)
    best = gap.masked_fill(~match, float("inf")).argmin(1)  # (P,)
    offset = (proposals.centre - centre[best]) / radius
    offset = torch.where(positive[:, None], offset, torch.zeros_like(offset))
    # the pitches of the matched pair: positives with the same two contacts
    same_pair = (
        (torch.linalg.vector_norm(pos_c1[best][:, None] - pos_c1[None], dim=-1) < 1e-9)
        & (torch.linalg.vector_norm(pos_c2[best][:, None] - pos_c2[None], dim=-1) < 1e-9)
        & positive[:, None]
    )  # (P, Q)
    rank = same_pair.cumsum(1) - 1
    take = same_pair & (rank < max_angles)
    cos = pos_cos.new_zeros(len(positive), max_angles)
    cos_mask = torch.zeros(len(positive), max_angles, dtype=torch.bool, device=cloud.device)
    rows = take.nonzero(as_tuple=True)
    cos[rows[0], rank[rows]] = pos_cos[rows[1]]
    cos_mask[rows[0], rank[rows]] = True
    return ProposalTargets(positive, offset, cos, cos_mask)


def grasp_from_proposal(
    contact: Tensor, cell_centre: Tensor, offset: Tensor, radius: float = CELL_RADIUS
) -> tuple[Tensor, Tensor]:
    """A proposal's grasp: centre = g - offset * radius, second contact = 2 centre - c.
    (..., 3) each -> (centre, second contact)."""
    centre = cell_centre - offset * radius
    return centre, 2.0 * centre - contact


def nms(
    centres: Tensor,
    quats_wxyz: Tensor,
    scores: Tensor,
    max_distance: float = NMS_DISTANCE,
    max_angle: float = NMS_ANGLE,
) -> Tensor:
    """Greedy non-maximum suppression of G grasps: centres (G, 3) m, quats_wxyz (G, 4),
    scores (G,). A kept grasp suppresses every lower-scored one within max_distance (centre)
    and max_angle (rotation, either finger order). Returns the kept indices, by score."""
    order = scores.argsort(descending=True, stable=True)
    c, q = centres[order], quats_wxyz[order]
    angle = 2.0 * torch.acos(symmetric_quat_dots(q, q).clamp(max=1.0))
    close = (torch.cdist(c, c) <= max_distance) & (angle <= max_angle)
    close = close.cpu().numpy()
    suppressed = np.zeros(len(order), dtype=bool)
    keep = []
    for i in range(len(order)):
        if suppressed[i]:
            continue
        keep.append(i)
        suppressed |= close[i]
    return order[torch.as_tensor(keep, dtype=torch.long, device=order.device)]
