"""GPNet's proposal geometry (REFERENCE.md, "GPNet details (code)"), in metres, table
frame: the grid and its cells, the (contact, cell) proposals, their local regions, the
labels of a proposal against the annotated grasps, a proposal's grasp, the NMS; and
`GPNetConfig`. l2g/models/gpnet.py's docstring describes the whole method."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from l2g.grasp import MAX_WIDTH
from l2g.models.deco import DeCoConfig
from l2g.models.encoders import EncoderSpec
from l2g.models.geometry import (
    symmetric_quat_dots,
)
from l2g.models.pointnet2 import PointNet2Config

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
    cloud: Tensor,
    cells: Tensor,
    max_distance: float = PROPOSAL_DISTANCE,
    contacts: Tensor | None = None,
) -> Proposals:
    """Every (point, cell) pair of cloud (N, 3) and the cells (C,) long closer than
    max_distance, ordered by point then cell; contacts (M,) long: only those points (the
    annotated contacts of a training view), else every point. Nothing is dropped."""
    grid = torch.as_tensor(grid_centres(), dtype=cloud.dtype, device=cloud.device)[cells]
    points = cloud if contacts is None else cloud[contacts]
    near = torch.cdist(points, grid) < max_distance  # (M, C)
    point, cell = near.nonzero(as_tuple=True)
    if contacts is not None:
        point = contacts[point]
    return Proposals(point, cells[cell], grid[cell])


def assign_contacts(
    cloud: Tensor, c1: Tensor, candidate: Tensor, visible: float = 0.0035
) -> tuple[Tensor, Tensor]:
    """Each annotated grasp given to one cloud point, as the authors' loader
    (tools/proposal.py:196-283): the point nearest to whichever of its two contacts has the
    nearer cloud point, when that is within `visible` (m); not every point within it.

    c1 (Q, 3): the first contact of each entry, an annotated grasp in one contact order
    (both orders of a grasp may be entries); candidate (Q,) long: the grasp of each entry.
    Returns (entries (K,) long, the chosen entry of each assigned grasp, ascending; points
    (K,) long, its cloud point)."""
    if len(c1) == 0 or len(cloud) == 0:
        empty = torch.zeros(0, dtype=torch.long, device=c1.device)
        return empty, empty.clone()
    gap, point = torch.cdist(c1, cloud).min(1)
    gap = gap.masked_fill(gap > visible, float("inf"))
    n = int(candidate.max().item()) + 1
    best = torch.full((n,), float("inf"), dtype=gap.dtype, device=c1.device)
    best.scatter_reduce_(0, candidate, gap, "amin")
    chosen = torch.isfinite(gap) & (gap == best[candidate])
    # a tie between a grasp's two orders: its first entry
    rows = chosen.nonzero()[:, 0]
    first = torch.full((n,), len(c1), dtype=torch.long, device=c1.device)
    first.scatter_reduce_(0, candidate[rows], rows, "amin")
    entries = first[first < len(c1)].sort().values
    return entries, point[entries]


def cap_proposals(proposals: Proposals, cap: int, generator: torch.Generator) -> Proposals:
    """At most `cap` proposals drawn uniformly (order kept); cap <= 0 keeps all."""
    if cap <= 0 or len(proposals) <= cap:
        return proposals
    keep = torch.randperm(len(proposals), generator=generator)[:cap].sort().values
    return proposals.subset(keep.to(proposals.contact.device))


def region_candidates(cloud: Tensor, max_distance: float = LOCAL_DISTANCE) -> Tensor:
    """(N, W) long: each point's neighbours closer than max_distance in cloud (N, 3), in
    cloud order, padded with N (W the largest count). Only these can join the local region
    of a proposal at that contact (`local_regions`), so a cloud's are found once."""
    n = cloud.shape[0]
    ball = torch.cdist(cloud, cloud) < max_distance  # (N, N)
    width = int(ball.sum(1).max().item()) if n else 0
    return torch.where(ball, torch.arange(n, device=cloud.device), n).sort(dim=1).values[:, :width]


def local_regions(
    cloud: Tensor,
    proposals: Proposals,
    k: int = LOCAL_POINTS,
    max_distance: float = LOCAL_DISTANCE,
    chunk: int = 4096,
    candidates: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """The local region of every proposal: (P, k) long indices into cloud (N, 3) of the first
    k points (in cloud order) with |p - c| (1 + |cos angle(c - g, p - c)|) < max_distance, and
    (P, k) bool which of them are real (a region may hold fewer than k points; the contact
    itself, at distance 0, always belongs). Only points within max_distance of the contact
    can qualify, so each contact's ball is found once and shared by its cells: candidates,
    the cloud's `region_candidates` (computed here when not given)."""
    n = cloud.shape[0]
    if candidates is None:
        candidates = region_candidates(cloud, max_distance)
    candidates = candidates.long()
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


def trim_regions(index: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """Regions index, valid (..., k) cut to the widest region's real points (at least one):
    the slots past it are padding in every region, so `region_max` gives the same result."""
    width = max(1, int(valid.sum(-1).max().item())) if valid.numel() else 1
    return index[..., :width], valid[..., :width]


@dataclass
class PairTable:
    """The annotated contact pairs of one view, each on the cloud point its grasps were
    assigned to (`assign_contacts`): point (R,) long, centre (R, 3) m, success (R,) bool (any
    of the pair's pitches succeeded), cos (R, A) the order-relative cosines of its first A
    successful pitches, cos_mask (R, A) which are real."""

    point: Tensor
    centre: Tensor
    success: Tensor
    cos: Tensor
    cos_mask: Tensor

    def __len__(self) -> int:
        return int(self.point.shape[0])


def pair_table(
    point: Tensor, c1: Tensor, c2: Tensor, cos: Tensor, label: Tensor, max_angles: int = 9
) -> PairTable:
    """The pairs of K assigned annotated grasps: point (K,) long, the cloud point each was
    given to; c1 (K, 3) its contact at that point, c2 (K, 3) the other, cos (K,) its cosine
    relative to the order c1 -> c2, label (K,) bool its success. Grasps with the same two
    contacts (in that order) are the pitches of one pair; a pair's cosines are those of its
    first max_angles successful pitches in annotation order (the authors keep at most 9
    grasps a contact and take the positive ones' angles, tools/proposal.py:196-283)."""
    k = len(point)
    if k == 0:
        empty = c1.new_zeros(0, max_angles)
        return PairTable(point[:0], c1[:0], label[:0].bool(), empty, empty.bool())
    _, pair = torch.unique(torch.cat([c1, c2], 1), dim=0, return_inverse=True)
    n_pairs = int(pair.max().item()) + 1
    first = torch.full((n_pairs,), k, dtype=torch.long, device=point.device)
    first.scatter_reduce_(0, pair, torch.arange(k, device=point.device), "amin")
    label = label.bool()
    success = torch.zeros(n_pairs, dtype=torch.bool, device=point.device)
    success[pair[label]] = True
    # the successful pitches of each pair in annotation order: rank among them
    good = label.nonzero()[:, 0]
    order = torch.sort(pair[good], stable=True).indices
    sorted_pair = pair[good][order]
    rank = torch.arange(len(good), device=point.device) - torch.searchsorted(
        sorted_pair, sorted_pair, right=False
    )
    take = rank < max_angles
    table_cos = cos.new_zeros(n_pairs, max_angles)
    mask = torch.zeros(n_pairs, max_angles, dtype=torch.bool, device=point.device)
    table_cos[sorted_pair[take], rank[take]] = cos[good][order][take]
    mask[sorted_pair[take], rank[take]] = True
    return PairTable(
        point=point[first],
        centre=0.5 * (c1[first] + c2[first]),
        success=success,
        cos=table_cos,
        cos_mask=mask,
    )


@dataclass
class ProposalTargets:
    """Labels of P proposals (tools/proposal.py:331-371). positive (P,) bool: the antipodal
    label, the cell lies within the cell radius of the centre of an annotated pair at the
    proposal's contact, successful or not; success (P,) bool: one such pair succeeded (the
    authors' gt score, the weight of the pose losses); offset (P, 3) (g - centre) / radius
    of the matched pair (the nearest successful one, else the nearest; zero where negative);
    cos (P, A), cos_mask (P, A) the successful pitches of that pair (none unless success)."""

    positive: Tensor
    success: Tensor
    offset: Tensor
    cos: Tensor
    cos_mask: Tensor


def proposal_targets(
    proposals: Proposals, table: PairTable, radius: float = CELL_RADIUS
) -> ProposalTargets:
    """Labels and targets of the proposals against the view's annotated pairs (metres). Only
    the pairs at a proposal's own contact point can match it (at most a few a point), so each
    proposal is compared with those alone. A proposal is positive when its cell centre is
    strictly within `radius` of the pair's centre (the authors' `<`)."""
    p, a = len(proposals), table.cos.shape[1]
    device = proposals.centre.device
    order = torch.sort(table.point, stable=True).indices
    sorted_point = table.point[order]
    start = torch.searchsorted(sorted_point, proposals.contact, right=False)
    end = torch.searchsorted(sorted_point, proposals.contact, right=True)
    width = int((end - start).max().item()) if p and len(table) else 0
    if width == 0:
        zero = torch.zeros(p, dtype=torch.bool, device=device)
        offset = proposals.centre.new_zeros(p, 3)
        cos = table.cos.new_zeros(p, a)
        return ProposalTargets(zero, zero.clone(), offset, cos, cos.bool())
    slots = start[:, None] + torch.arange(width, device=device)  # (P, W)
    real = slots < end[:, None]
    cand = order[slots.clamp(max=len(table) - 1)]  # (P, W) pair indices
    gap = torch.linalg.vector_norm(proposals.centre[:, None] - table.centre[cand], dim=-1)
    match = real & (gap < radius)
    good = match & table.success[cand]
    # the nearest successful pair, else the nearest: a failed pair is ranked past any gap
    key = gap + (~table.success[cand]).to(gap.dtype) * (2.0 * radius)
    best = cand.gather(1, key.masked_fill(~match, float("inf")).argmin(1, keepdim=True))[:, 0]
    positive, success = match.any(1), good.any(1)
    offset = (proposals.centre - table.centre[best]) / radius
    offset = torch.where(positive[:, None], offset, torch.zeros_like(offset))
    cos = torch.where(success[:, None], table.cos[best], torch.zeros_like(table.cos[best]))
    return ProposalTargets(positive, success, offset, cos, table.cos_mask[best] & success[:, None])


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
    block: int = 2048,
) -> Tensor:
    """Greedy non-maximum suppression of G grasps: centres (G, 3) m, quats_wxyz (G, 4),
    scores (G,). A kept grasp suppresses every lower-scored one within max_distance (centre)
    and max_angle (rotation, either finger order). Returns the kept indices, by score.

    Exact greedy NMS in blocks of `block` grasps (by score): a block is first checked against
    the grasps already kept, then greedily within itself, so memory is (kept + block) x block
    instead of G x G (an untrained network can let tens of thousands of grasps through)."""
    order = scores.argsort(descending=True, stable=True)
    c, q = centres[order], quats_wxyz[order]

    def close(i: slice, j: slice | Tensor) -> Tensor:
        angle = 2.0 * torch.acos(symmetric_quat_dots(q[j], q[i]).clamp(max=1.0))
        return (torch.cdist(c[j], c[i]) <= max_distance) & (angle <= max_angle)

    kept = torch.zeros(0, dtype=torch.long, device=order.device)
    for start in range(0, len(order), block):
        rows = slice(start, min(start + block, len(order)))
        suppressed = close(rows, kept).any(0).cpu().numpy()  # by earlier blocks' kept grasps
        inner = close(rows, rows).cpu().numpy()
        keep = []
        for i in range(len(suppressed)):
            if suppressed[i]:
                continue
            keep.append(i)
            suppressed |= inner[i]
        kept = torch.cat(
            [kept, start + torch.as_tensor(keep, dtype=torch.long, device=kept.device)]
        )
    return order[kept]


VISIBLE = 0.0035  # m: an annotated contact is in the view when a cloud point is this close


MAX_ANGLES = 9  # annotated pitches of a contact pair the angle loss takes its minimum over


REGION_CHUNK = 1 << 24  # elements of the (proposals, k, width) tensor the region max holds


PREDICT_CHUNK = 16384  # proposals per step of `GPNet.predict`


@dataclass(frozen=True)
class GPNetConfig:
    """GPNet hyper-parameters; defaults are the authors' code's (REFERENCE.md, "GPNet details").

    encoder: the point-cloud encoder (PointNet2Config, the authors'; or DeCoConfig).
    region_width: the width of the local-region networks (one hidden layer shared by every
    region point, max-pooled; `RegionNetwork`) and of the heads' hidden layers. 128 is the
    authors' per-point feature width, the natural size for a feature that summarises them.
    train_proposals: proposals sampled per training view (4000), positive_share of them
    antipodal-positive (0.5) and success_share of those at a successful pair (0.5): the
    authors' 1000 / 1000 / 2000 (tools/proposal.py:571-624). grasp_samples: annotated grasps
    per view for the grasp classifier (1000), grasp_positive_share of them successful (0.3;
    the authors' sample_num and --posi_ratio). A stratum with fewer entries than its share is
    taken whole and filled with repeats, as the authors'. angle_weight: weight of the pitch
    loss (0.01). score_min: the threshold on both the antipodal and the grasp classifier's
    probabilities at inference (0.5). max_width: the gripper's opening (m); wider predicted
    grasps are dropped. proposal_cap: at most this many proposals scored at inference, drawn
    at random (0: every proposal, the authors'); the predictions report how many were
    dropped. nms_distance (m) and nms_angle (rad): the NMS thresholds. visible: the distance
    (m) within which an annotated contact is given to its nearest cloud point.
    """

    encoder: EncoderSpec = field(default_factory=PointNet2Config)
    region_width: int = 128
    train_proposals: int = 4000
    positive_share: float = 0.5
    success_share: float = 0.5
    grasp_samples: int = 1000
    grasp_positive_share: float = 0.3
    angle_weight: float = 0.01
    score_min: float = 0.5
    max_width: float = MAX_WIDTH
    proposal_cap: int = 0
    nms_distance: float = NMS_DISTANCE
    nms_angle: float = NMS_ANGLE
    visible: float = VISIBLE

    def __post_init__(self) -> None:
        if not isinstance(self.encoder, (PointNet2Config, DeCoConfig)):
            raise ValueError(
                f"GPNetConfig.encoder must be a PointNet2Config or DeCoConfig, got "
                f"{type(self.encoder).__name__}"
            )
        for name in ("region_width", "train_proposals", "grasp_samples"):
            if getattr(self, name) < 1:
                raise ValueError(f"GPNetConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("positive_share", "success_share", "grasp_positive_share", "score_min"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"GPNetConfig.{name} must be in [0, 1], got {getattr(self, name)}")
        if self.proposal_cap < 0:
            raise ValueError(
                f"GPNetConfig.proposal_cap must be >= 0 (0: no cap), got {self.proposal_cap}"
            )
        if self.angle_weight < 0:
            raise ValueError(f"GPNetConfig.angle_weight must be >= 0, got {self.angle_weight}")
        for name in ("max_width", "nms_distance", "visible"):
            if getattr(self, name) <= 0:
                raise ValueError(
                    f"GPNetConfig.{name} must be > 0 (metres), got {getattr(self, name)}"
                )
        if not 0.0 <= self.nms_angle <= math.pi:
            raise ValueError(f"GPNetConfig.nms_angle must be in [0, pi] rad, got {self.nms_angle}")
