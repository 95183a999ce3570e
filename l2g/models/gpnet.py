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

The network (`GPNet`, `GPNetConfig`): the shared encoder on the cloud in the normalised frame
(`l2g.models.geometry.NORMALISE`), a max-pooled point network over each proposal's local region
(`RegionNetwork`), and three heads: antipodal classifier, pose head (offset, cosine), grasp
classifier. Training data per view: `training_targets`, batched by `collate_targets`; the loss
`gpnet_loss`; inference `GPNet.predict`. Geometry stays in metres throughout; the conversion
to the normalised frame happens only at the encoder's input.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import pairwise

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from l2g.grasp import MAX_WIDTH
from l2g.models.deco import DeCoConfig
from l2g.models.encoders import EncoderSpec, build_encoder
from l2g.models.geometry import (
    contacts_to_pose_torch,
    denormalise_points,
    normalise_points,
    ordered_to_canonical_cos_torch,
    symmetric_quat_dots,
)
from l2g.models.pointnet2 import PointNet2Config, gather_points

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
class ProposalTargets:
    """Labels of P proposals: positive (P,) bool; offset (P, 3) (g - centre) / radius of the
    nearest matching positive (zero where negative); cos (P, A) the order-relative cosines of
    every positive pitch of that contact pair, cos_mask (P, A) which are real."""

    positive: Tensor
    offset: Tensor
    cos: Tensor
    cos_mask: Tensor


def pair_pitches(
    pos_c1: Tensor, pos_c2: Tensor, pos_cos: Tensor, max_angles: int = 9
) -> tuple[Tensor, Tensor, Tensor]:
    """The annotated pitches of each ordered contact pair: pair (Q,) long, the pair of each
    annotation (equal contacts, in that order), and per pair cos (R, max_angles), mask (R,
    max_angles) its first max_angles cosines in annotation order."""
    q = len(pos_c1)
    if q == 0:
        empty = pos_cos.new_zeros(0, max_angles)
        return torch.zeros(0, dtype=torch.long, device=pos_c1.device), empty, empty.bool()
    _, pair = torch.unique(torch.cat([pos_c1, pos_c2], 1), dim=0, return_inverse=True)
    order = torch.sort(pair, stable=True).indices
    sorted_pair = pair[order]
    first = torch.searchsorted(sorted_pair, sorted_pair, right=False)
    rank = torch.arange(q, device=pair.device) - first
    take = rank < max_angles
    n_pairs = int(pair.max().item()) + 1
    cos = pos_cos.new_zeros(n_pairs, max_angles)
    mask = torch.zeros(n_pairs, max_angles, dtype=torch.bool, device=pos_c1.device)
    cos[sorted_pair[take], rank[take]] = pos_cos[order[take]]
    mask[sorted_pair[take], rank[take]] = True
    return pair, cos, mask


def proposal_targets(
    cloud: Tensor,
    proposals: Proposals,
    pos_c1: Tensor,
    pos_c2: Tensor,
    pos_cos: Tensor,
    visible: float = 0.0035,
    radius: float = CELL_RADIUS,
    max_angles: int = 9,
    pitches: tuple[Tensor, Tensor, Tensor] | None = None,
) -> ProposalTargets:
    """Labels and targets of the proposals of cloud (N, 3) from the positive annotations
    pos_c1, pos_c2 (Q, 3), pos_cos (Q,) (order-relative cosines; pass both contact orders,
    the second with the cosine negated). Metres. pitches: their `pair_pitches` (computed
    here when not given)."""
    pair, pair_cos, pair_mask = pitches or pair_pitches(pos_c1, pos_c2, pos_cos, max_angles)
    contact = cloud[proposals.contact]  # (P, 3)
    centre = 0.5 * (pos_c1 + pos_c2)  # (Q, 3)
    at_contact = torch.cdist(contact, pos_c1) <= visible  # (P, Q)
    gap = torch.cdist(proposals.centre, centre)  # (P, Q)
    match = at_contact & (gap <= radius)
    positive = match.any(1)
    best = gap.masked_fill(~match, float("inf")).argmin(1)  # (P,)
    offset = (proposals.centre - centre[best]) / radius
    offset = torch.where(positive[:, None], offset, torch.zeros_like(offset))
    if len(pair):  # the pitches of the matched pair: positives with the same two contacts
        cos = torch.where(positive[:, None], pair_cos[pair[best]], 0.0)
        cos_mask = pair_mask[pair[best]] & positive[:, None]
    else:
        cos = pos_cos.new_zeros(len(positive), max_angles)
        cos_mask = torch.zeros(len(positive), max_angles, dtype=torch.bool, device=cloud.device)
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


# --------------------------------------------------------------------------------------------
# The network, its training targets, loss and inference.
# --------------------------------------------------------------------------------------------

VISIBLE = 0.0035  # m: an annotated contact is in the view when a cloud point is this close
MAX_ANGLES = 9  # annotated pitches of a contact pair the angle loss takes its minimum over
REGION_CHUNK = 1 << 24  # elements of the (proposals, k, width) tensor the region max holds
PREDICT_CHUNK = 16384  # proposals per step of `GPNet.predict`


@dataclass(frozen=True)
class GPNetConfig:
    """GPNet hyper-parameters; defaults are the authors' (REFERENCE.md, "GPNet details").

    encoder: the point-cloud encoder (PointNet2Config, the authors'; or DeCoConfig).
    region_width: the width of the local-region network (one hidden layer shared by every
    region point, max-pooled; `RegionNetwork`) and of the heads' hidden layers. 128 is the
    authors' per-point feature width, the natural size for a feature that summarises them.
    train_proposals: proposals sampled per training view (4000), positive_share of them
    positive where there are enough (0.5). grasp_samples: annotated grasps per view for the
    grasp classifier (2000), grasp_positive_share of them successful where there are enough
    (0.5). angle_weight: weight of the pitch loss (0.01). score_min: the threshold on both the
    antipodal and the grasp classifier's probabilities at inference (0.5). max_width: the
    gripper's opening (m); wider predicted grasps are dropped. proposal_cap: at most this many
    proposals scored at inference, drawn at random (0: every proposal, the authors'); the
    predictions report how many were dropped. nms_distance (m) and nms_angle (rad): the NMS
    thresholds. visible: the distance (m) within which an annotated contact counts as a
    cloud point (labels, grasp-classifier samples).
    """

    encoder: EncoderSpec = field(default_factory=PointNet2Config)
    region_width: int = 128
    train_proposals: int = 4000
    positive_share: float = 0.5
    grasp_samples: int = 2000
    grasp_positive_share: float = 0.5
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
        for name in ("positive_share", "grasp_positive_share", "score_min"):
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


def _numpy_rng(generator: torch.Generator) -> np.random.Generator:
    """A numpy generator seeded from the torch one (the cell functions take numpy's)."""
    return np.random.default_rng(int(torch.randint(0, 2**62, (1,), generator=generator)))


def _draw(positive: Tensor, total: int, share: float, generator: torch.Generator) -> Tensor:
    """Sorted indices of at most `total` of the entries of positive (M,) bool: share of them
    positive where there are enough, the rest negative, and positives again where negatives
    run out."""
    pos, neg = positive.nonzero()[:, 0], (~positive).nonzero()[:, 0]
    n_pos = min(len(pos), round(total * share))
    n_neg = min(len(neg), total - n_pos)
    n_pos = min(len(pos), total - n_neg)
    pick_pos = pos[torch.randperm(len(pos), generator=generator)[:n_pos].to(pos.device)]
    pick_neg = neg[torch.randperm(len(neg), generator=generator)[:n_neg].to(neg.device)]
    return torch.cat([pick_pos, pick_neg]).sort().values


def _targets_near_positives(
    cloud: Tensor,
    proposals: Proposals,
    first: Tensor,
    second: Tensor,
    cos: Tensor,
    visible: float,
    max_elements: int = 1 << 22,
) -> ProposalTargets:
    """`proposal_targets` of many proposals with bounded memory: only proposals whose contact
    lies within `visible` of a positive first contact can be positive, so only those are
    labelled (in chunks); the others get the negative targets."""
    p = len(proposals)
    targets = ProposalTargets(
        positive=torch.zeros(p, dtype=torch.bool, device=cloud.device),
        offset=cloud.new_zeros(p, 3),
        cos=cloud.new_zeros(p, MAX_ANGLES),
        cos_mask=torch.zeros(p, MAX_ANGLES, dtype=torch.bool, device=cloud.device),
    )
    if len(first) == 0 or p == 0:
        return targets
    near_point = torch.cdist(cloud, first).amin(1) <= visible  # (N,)
    rows = near_point[proposals.contact].nonzero()[:, 0]
    chunk = max(1, max_elements // len(first))
    pitches = pair_pitches(first, second, cos, MAX_ANGLES)
    for start in range(0, len(rows), chunk):
        r = rows[start : start + chunk]
        t = proposal_targets(
            cloud,
            proposals.subset(r),
            first,
            second,
            cos,
            visible=visible,
            max_angles=MAX_ANGLES,
            pitches=pitches,
        )
        targets.positive[r], targets.offset[r] = t.positive, t.offset
        targets.cos[r], targets.cos_mask[r] = t.cos, t.cos_mask
    return targets


@dataclass
class GPNetTargets:
    """The training data of one view (metres, table frame; indices into the view's cloud).

    proposals: P sampled (contact, cell) pairs; region_index, region_valid: (P, LOCAL_POINTS)
    their local regions (`local_regions`); targets: their `ProposalTargets`.
    grasp: S proposals carrying the grasp classifier's samples, with their regions
    grasp_index, grasp_valid (S, LOCAL_POINTS); grasp_offset (S, 3) (cell centre - grasp
    centre) / CELL_RADIUS and grasp_cos (S,) the annotated grasps as the pose head would
    express them on that proposal; grasp_label (S,) float in {0, 1} their success.
    n_candidates, n_positive_candidates: the view's proposals before sampling, and how many
    of them were positive.
    """

    proposals: Proposals
    region_index: Tensor
    region_valid: Tensor
    targets: ProposalTargets
    grasp: Proposals
    grasp_index: Tensor
    grasp_valid: Tensor
    grasp_offset: Tensor
    grasp_cos: Tensor
    grasp_label: Tensor
    n_candidates: int
    n_positive_candidates: int


@dataclass
class ViewCandidates:
    """Every proposal of one training view with its labels, computed once per view: the cells
    (`training_cells`, drawn once per view from its seed), the proposals within reach
    (`make_proposals`) and, for the positive ones only, their targets (a negative's are 0).
    positive_index (Q,) long into the candidates, positive_targets their ProposalTargets;
    regions the cloud's `region_candidates` (int32: the local regions of each draw)."""

    candidates: Proposals
    positive: Tensor
    positive_index: Tensor
    positive_targets: ProposalTargets
    regions: Tensor

    def targets(self, pick: Tensor) -> ProposalTargets:
        """The ProposalTargets of candidates pick (M,) long."""
        p = len(pick)
        device = pick.device
        out = ProposalTargets(
            positive=self.positive[pick],
            offset=torch.zeros(p, 3, device=device),
            cos=torch.zeros(p, MAX_ANGLES, device=device),
            cos_mask=torch.zeros(p, MAX_ANGLES, dtype=torch.bool, device=device),
        )
        slot = torch.full((len(self.positive),), -1, dtype=torch.long, device=device)
        slot[self.positive_index] = torch.arange(len(self.positive_index), device=device)
        rows = slot[pick]
        hit = rows >= 0
        t = self.positive_targets
        out.offset[hit] = t.offset[rows[hit]].to(out.offset)
        out.cos[hit] = t.cos[rows[hit]].to(out.cos)
        out.cos_mask[hit] = t.cos_mask[rows[hit]]
        return out


def view_candidates(
    cloud_m: Tensor,
    box_low: np.ndarray | Tensor,
    box_high: np.ndarray | Tensor,
    pos_c1: Tensor,
    pos_c2: Tensor,
    pos_cos: Tensor,
    cfg: GPNetConfig,
    rng: np.random.Generator,
) -> ViewCandidates:
    """The labelled proposals of one view (`ViewCandidates`); arguments as
    `training_targets`, rng draws the training cells."""
    device = cloud_m.device
    low, high = (
        np.asarray(b.detach().cpu() if isinstance(b, Tensor) else b, dtype=np.float64)
        for b in (box_low, box_high)
    )
    cells = torch.as_tensor(training_cells(low, high, rng), device=device)
    candidates = make_proposals(cloud_m, cells)
    first, second = torch.cat([pos_c1, pos_c2]), torch.cat([pos_c2, pos_c1])
    cos = torch.cat([pos_cos, -pos_cos])
    labels = _targets_near_positives(cloud_m, candidates, first, second, cos, cfg.visible)
    index = labels.positive.nonzero()[:, 0]
    return ViewCandidates(
        candidates=candidates,
        positive=labels.positive,
        positive_index=index,
        positive_targets=ProposalTargets(
            labels.positive[index], labels.offset[index], labels.cos[index], labels.cos_mask[index]
        ),
        regions=region_candidates(cloud_m).int(),
    )


def sample_targets(
    cloud_m: Tensor,
    view: ViewCandidates,
    grasp_c1: Tensor,
    grasp_c2: Tensor,
    grasp_cos: Tensor,
    grasp_label: Tensor,
    cfg: GPNetConfig,
    generator: torch.Generator,
) -> GPNetTargets:
    """One training draw of a view (`training_targets`' second half): up to
    cfg.train_proposals of its candidates and cfg.grasp_samples of its annotated grasps, with
    their local regions; deterministic given the generator."""
    device, dtype = cloud_m.device, cloud_m.dtype
    pick = _draw(view.positive, cfg.train_proposals, cfg.positive_share, generator)
    proposals = view.candidates.subset(pick)
    targets = view.targets(pick)

    label = grasp_label.to(device).bool()
    if len(grasp_c1):
        gap, nearest = torch.cdist(grasp_c1, cloud_m).min(1)
        seen = (gap <= cfg.visible).nonzero()[:, 0]
    else:
        nearest = seen = torch.zeros(0, dtype=torch.long, device=device)
    chosen = _draw(label[seen], cfg.grasp_samples, cfg.grasp_positive_share, generator)
    chosen = seen[chosen]
    grid = torch.as_tensor(grid_centres(), dtype=dtype, device=device)
    g_centre = 0.5 * (grasp_c1[chosen] + grasp_c2[chosen])
    g_cell = torch.cdist(g_centre, grid).argmin(1) if len(chosen) else chosen
    grasp = Proposals(nearest[chosen], g_cell, grid[g_cell])

    index, valid = local_regions(
        cloud_m,
        Proposals(
            torch.cat([proposals.contact, grasp.contact]),
            torch.cat([proposals.cell, grasp.cell]),
            torch.cat([proposals.centre, grasp.centre]),
        ),
        candidates=view.regions,
    )
    p = len(proposals)
    return GPNetTargets(
        proposals=proposals,
        region_index=index[:p],
        region_valid=valid[:p],
        targets=targets,
        grasp=grasp,
        grasp_index=index[p:],
        grasp_valid=valid[p:],
        grasp_offset=(grasp.centre - g_centre) / CELL_RADIUS,
        grasp_cos=grasp_cos[chosen].to(dtype),
        grasp_label=label[chosen].to(dtype),
        n_candidates=len(view.candidates),
        n_positive_candidates=int(view.positive.sum()),
    )


def training_targets(
    cloud_m: Tensor,
    box_low: np.ndarray | Tensor,
    box_high: np.ndarray | Tensor,
    pos_c1: Tensor,
    pos_c2: Tensor,
    pos_cos: Tensor,
    grasp_c1: Tensor,
    grasp_c2: Tensor,
    grasp_cos: Tensor,
    grasp_label: Tensor,
    cfg: GPNetConfig,
    generator: torch.Generator,
) -> GPNetTargets:
    """GPNet's training data for one view, deterministic given the generator. Metres:
    `view_candidates` (once per view in training) then `sample_targets` (each draw).

    cloud_m: (N, 3) the view's cloud; box_low, box_high: (3,) the object mesh's bounding box;
    pos_c1, pos_c2: (Q, 3), pos_cos: (Q,) the positive annotations visible in the view, cosines
    relative to the order c1 -> c2 (both contact orders are added here); grasp_c1, grasp_c2:
    (R, 3), grasp_cos: (R,), grasp_label: (R,) the view's annotated grasps, successful and
    not, for the grasp classifier.

    Proposals: `training_cells` (box) + `make_proposals`, labelled by `proposal_targets`, then
    up to cfg.train_proposals drawn, cfg.positive_share of them positive where there are
    enough (the rest negative; positives again where negatives run out).

    Grasp-classifier samples (REFERENCE.md says only "2000 grasps"): up to cfg.grasp_samples
    annotated grasps whose first contact has a cloud point within cfg.visible (others have no
    region at their contact), cfg.grasp_positive_share of them successful where there are
    enough. Each is put on a proposal as the one the network would score it on: the contact
    is the cloud point nearest its first contact, the cell the grid cell (of all 1000) nearest
    its centre, so |offset| <= 1/2 for a centre inside the grid; the region is that proposal's
    local region, the offset (cell centre - grasp centre) / CELL_RADIUS and the cosine the
    annotated one (order-relative to its first contact). At test the classifier scores the
    pose head's grasp on its own proposal, whose offset can reach 1 (a positive's cell lies
    within a radius of its centre); pass the grasps in both contact orders (the second with
    the cosine negated) to train it on both.
    """
    rng = _numpy_rng(generator)
    view = view_candidates(cloud_m, box_low, box_high, pos_c1, pos_c2, pos_cos, cfg, rng)
    return sample_targets(cloud_m, view, grasp_c1, grasp_c2, grasp_cos, grasp_label, cfg, generator)


@dataclass
class GPNetBatch:
    """B views' `GPNetTargets` padded to P proposals and S grasp samples; the masks say which
    entries are real (padding: contact 0, region the single point 0 marked invalid, zero
    targets). Proposal fields (B, P, ...): contact, centre (m), region_index, region_valid,
    positive, offset (B, P, 3), cos, cos_mask (B, P, MAX_ANGLES), proposal_mask. Grasp-sample fields
    (B, S, ...): grasp_contact, grasp_centre (the cells' centres, m), grasp_index, grasp_valid,
    grasp_offset, grasp_cos, grasp_label, grasp_mask."""

    contact: Tensor
    centre: Tensor
    region_index: Tensor
    region_valid: Tensor
    positive: Tensor
    offset: Tensor
    cos: Tensor
    cos_mask: Tensor
    proposal_mask: Tensor
    grasp_contact: Tensor
    grasp_centre: Tensor
    grasp_index: Tensor
    grasp_valid: Tensor
    grasp_offset: Tensor
    grasp_cos: Tensor
    grasp_label: Tensor
    grasp_mask: Tensor

    def to(self, device: torch.device | str) -> GPNetBatch:
        return GPNetBatch(**{k: v.to(device) for k, v in vars(self).items()})


def _pad_stack(rows: list[Tensor], length: int) -> Tensor:
    """Tensors (L_b, ...) -> (B, length, ...) zero-padded."""
    out = rows[0].new_zeros(len(rows), length, *rows[0].shape[1:])
    for b, r in enumerate(rows):
        out[b, : len(r)] = r
    return out


def collate_targets(views: list[GPNetTargets]) -> GPNetBatch:
    """Pad a list of views' `GPNetTargets` into one `GPNetBatch` (at least one entry of each
    kind, so a view without grasp samples still batches)."""
    if not views:
        raise ValueError("collate_targets: no views to batch")
    p = max(1, *(len(v.proposals) for v in views))
    s = max(1, *(len(v.grasp) for v in views))

    def mask(lengths: list[int], n: int) -> Tensor:
        device = views[0].region_index.device
        return torch.arange(n, device=device)[None] < torch.tensor(lengths, device=device)[:, None]

    region_index, region_valid = trim_regions(
        _pad_stack([v.region_index for v in views], p),
        _pad_stack([v.region_valid for v in views], p),
    )
    grasp_index, grasp_valid = trim_regions(
        _pad_stack([v.grasp_index for v in views], s),
        _pad_stack([v.grasp_valid for v in views], s),
    )
    return GPNetBatch(
        contact=_pad_stack([v.proposals.contact for v in views], p),
        centre=_pad_stack([v.proposals.centre for v in views], p),
        region_index=region_index,
        region_valid=region_valid,
        positive=_pad_stack([v.targets.positive for v in views], p),
        offset=_pad_stack([v.targets.offset for v in views], p),
        cos=_pad_stack([v.targets.cos for v in views], p),
        cos_mask=_pad_stack([v.targets.cos_mask for v in views], p),
        proposal_mask=mask([len(v.proposals) for v in views], p),
        grasp_contact=_pad_stack([v.grasp.contact for v in views], s),
        grasp_centre=_pad_stack([v.grasp.centre for v in views], s),
        grasp_index=grasp_index,
        grasp_valid=grasp_valid,
        grasp_offset=_pad_stack([v.grasp_offset for v in views], s),
        grasp_cos=_pad_stack([v.grasp_cos for v in views], s),
        grasp_label=_pad_stack([v.grasp_label for v in views], s),
        grasp_mask=mask([len(v.grasp) for v in views], s),
    )


def region_max(
    terms: Tensor, index: Tensor, valid: Tensor, max_elements: int = REGION_CHUNK
) -> Tensor:
    """max over each region's valid points of terms: (B, N, H), regions index, valid:
    (B, P, k) -> (B, P, H) (a region without a valid point gets its first index's row).

    The argmax is found without autograd, in chunks of proposals (memory max_elements), and
    the maxima are then gathered from terms: the same values and the same (sub)gradient as
    a max over the gathered (B, P, k, H) tensor, without keeping it for the backward pass."""
    b, p, k = index.shape
    h = terms.shape[-1]
    chunk = max(1, max_elements // max(1, b * k * h))
    winners = []
    with torch.no_grad():
        for start in range(0, p, chunk):
            idx = index[:, start : start + chunk]  # (B, p, k)
            vals = gather_points(terms, idx)  # (B, p, k, H), rows copied whole
            vals.masked_fill_(~valid[:, start : start + chunk, :, None], float("-inf"))
            winners.append(torch.gather(idx, 2, vals.max(2).indices))  # (B, p, H) point indices
    point = torch.cat(winners, 1) if winners else index.new_zeros(b, 0, h)
    return torch.gather(terms, 1, point)


class RegionNetwork(nn.Module):
    """The local-region feature of proposals (contact c, cell centre g), metres:
    max over the region's points j of ReLU(W_f f_j + W_p (p_j - c) / LOCAL_DISTANCE
    + W_g (g - c) / PROPOSAL_DISTANCE + b), f_j the encoder's features of point p_j.

    A point network with one hidden layer shared by the region's points, max-pooled (the
    relative coordinates scaled to about [-1, 1]: regions span 11 mm, cells lie within 75 mm).
    Computed exactly in the cheap form max_j ReLU(a_j + e) = ReLU(max_j a_j + e) (ReLU is
    monotone) with a_j = W_f f_j + W_p p_j / LOCAL_DISTANCE once per cloud point
    (`point_terms`) and e = W_g (g - c) / PROPOSAL_DISTANCE - W_p c / LOCAL_DISTANCE + b once
    per proposal, so no (proposal, region point, width) tensor is differentiated."""

    def __init__(self, point_dim: int, width: int) -> None:
        super().__init__()
        self.feature = nn.Linear(point_dim, width)
        self.point = nn.Linear(3, width, bias=False)
        self.cell = nn.Linear(3, width, bias=False)

    def point_terms(self, features: Tensor, cloud_m: Tensor) -> Tensor:
        """features: (B, N, C), cloud_m: (B, N, 3) -> a: (B, N, width)."""
        return self.feature(features) + self.point(cloud_m / LOCAL_DISTANCE)

    def forward(
        self, terms: Tensor, contact_m: Tensor, centre_m: Tensor, index: Tensor, valid: Tensor
    ) -> Tensor:
        """terms: (B, N, width) from `point_terms`; contact_m, centre_m: (B, P, 3); index,
        valid: (B, P, k) the regions -> (B, P, width)."""
        e = self.cell((centre_m - contact_m) / PROPOSAL_DISTANCE) - self.point(
            contact_m / LOCAL_DISTANCE
        )
        return torch.relu(region_max(terms, index, valid) + e)


def _mlp(dims: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(pairwise(dims)):
        layers.append(nn.Linear(a, b))
        if i < len(dims) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class GPNet(nn.Module):
    """Encoder + local-region network + antipodal classifier, pose head and grasp classifier.

    The encoder sees the cloud in L2G's normalised frame (`l2g.models.geometry.NORMALISE`);
    all proposal geometry (regions, offsets, widths, NMS) is in metres, table frame. A
    proposal's feature z = ReLU(W [region feature, contact's encoder feature] + b)
    (cfg.region_width); the heads on z: antipodal logit (width -> width -> 1), pose
    (width -> width -> 4: the centre offset in cell radii, tanh, and the pitch cosine
    relative to the order contact -> second contact, tanh), grasp logit ([z, offset, cos]
    -> width -> width -> 1). Hidden layers ReLU; the global feature is not used.
    """

    def __init__(self, cfg: GPNetConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or GPNetConfig()
        c, h = cfg.encoder.point_dim, cfg.region_width
        self.encoder = build_encoder(cfg.encoder)
        self.region = RegionNetwork(c, h)
        self.trunk = nn.Sequential(nn.Linear(h + c, h), nn.ReLU())
        self.antipodal = _mlp([h, h, 1])
        self.pose = _mlp([h, h, 4])
        self.grasp = _mlp([h + 4, h, h, 1])

    def _proposal_features(
        self,
        features: Tensor,
        terms: Tensor,
        cloud_m: Tensor,
        contact: Tensor,
        centre: Tensor,
        index: Tensor,
        valid: Tensor,
    ) -> Tensor:
        """(B, P, region_width) features z of the proposals contact (B, P) long, centre
        (B, P, 3) m with regions index, valid (B, P, k)."""
        contact_m = gather_points(cloud_m, contact)
        region = self.region(terms, contact_m, centre, index, valid)
        return self.trunk(torch.cat([region, gather_points(features, contact)], dim=-1))

    def _pose(self, z: Tensor) -> tuple[Tensor, Tensor]:
        out = torch.tanh(self.pose(z))
        return out[..., :3], out[..., 3]

    def _grasp_logits(self, z: Tensor, offset: Tensor, cos: Tensor) -> Tensor:
        return self.grasp(torch.cat([z, offset, cos[..., None]], dim=-1))[..., 0]

    def forward_train(
        self,
        cloud_n: Tensor,
        batch: GPNetBatch,
        indices: object = None,
        encoded: tuple[Tensor, Tensor] | None = None,
    ) -> dict[str, Tensor]:
        """One training pass. cloud_n: (B, N, 3) the clouds in the normalised frame (those the
        batch's indices refer to); indices: the encoder's `precompute(cloud_n)`; encoded:
        (point features (B, N, C), global feature) computed beforehand, e.g. by a frozen
        encoder under no_grad (then self.encoder is not run). Returns antipodal_logits (B, P),
        offset (B, P, 3), cos (B, P) per padded proposal and grasp_logits (B, S) per padded
        grasp sample (scored with its annotated offset and cosine)."""
        if cloud_n.dim() != 3 or cloud_n.shape[-1] != 3:
            raise ValueError(
                f"GPNet: the cloud must have shape (B, N, 3), got {tuple(cloud_n.shape)}"
            )
        features, _ = self.encoder(cloud_n, indices) if encoded is None else encoded
        cloud_m = denormalise_points(cloud_n)
        terms = self.region.point_terms(features, cloud_m)
        z = self._proposal_features(
            features,
            terms,
            cloud_m,
            batch.contact,
            batch.centre,
            batch.region_index,
            batch.region_valid,
        )
        offset, cos = self._pose(z)
        zg = self._proposal_features(
            features,
            terms,
            cloud_m,
            batch.grasp_contact,
            batch.grasp_centre,
            batch.grasp_index,
            batch.grasp_valid,
        )
        return {
            "antipodal_logits": self.antipodal(z)[..., 0],
            "offset": offset,
            "cos": cos,
            "grasp_logits": self._grasp_logits(zg, batch.grasp_offset, batch.grasp_cos),
        }

    @torch.no_grad()
    def predict(
        self, cloud_m: Tensor, generator: torch.Generator, cap: int | None = None
    ) -> dict[str, Tensor | int]:
        """GPNet's inference on one cloud_m: (N, 3), metres, table frame.

        Cells `test_cells` (seeded by the generator), every proposal of `make_proposals`
        unless cap (default cfg.proposal_cap) > 0 draws at most that many (`cap_proposals`).
        In chunks of PREDICT_CHUNK proposals: regions, antipodal probability >= score_min
        kept, the pose head's grasp (`grasp_from_proposal`: centre = g - offset * radius,
        c2 = 2 centre - c1), scored by the grasp classifier. Kept: score >= score_min, width
        < max_width, centre z > 0; then `nms` on the canonical poses.

        Returns c1, c2 (G, 3) m, cos (G,) relative to the order c1 -> c2 (as `L2GNet.predict`;
        `l2g.grasp.ordered_to_canonical_cos` gives the dataset's), scores (G,) the grasp
        classifier's, antipodal (G,) the antipodal probabilities, all sorted by score
        (descending); n_proposals the proposals formed, n_scored those scored, n_capped
        the ones the cap dropped (n_proposals - n_scored)."""
        cfg = self.cfg
        cap = cfg.proposal_cap if cap is None else cap
        cells = test_cells(cloud_m.detach().cpu().numpy(), _numpy_rng(generator))
        proposals = make_proposals(cloud_m, torch.as_tensor(cells, device=cloud_m.device))
        n_proposals = len(proposals)
        proposals = cap_proposals(proposals, cap, generator)
        cloud_b = cloud_m[None]
        features, _ = self.encoder(normalise_points(cloud_b))
        terms = self.region.point_terms(features, cloud_b)
        regions = region_candidates(cloud_m)
        parts: list[list[Tensor]] = []
        for start in range(0, len(proposals), PREDICT_CHUNK):
            sub = proposals.subset(slice(start, start + PREDICT_CHUNK))
            index, valid = trim_regions(*local_regions(cloud_m, sub, candidates=regions))
            z = self._proposal_features(
                features,
                terms,
                cloud_b,
                sub.contact[None],
                sub.centre[None],
                index[None],
                valid[None],
            )[0]
            antipodal = torch.sigmoid(self.antipodal(z)[..., 0])
            keep = antipodal >= cfg.score_min
            z, sub, antipodal = z[keep], sub.subset(keep), antipodal[keep]
            offset, cos = self._pose(z)
            c1 = cloud_m[sub.contact]
            centre, c2 = grasp_from_proposal(c1, sub.centre, offset)
            scores = torch.sigmoid(self._grasp_logits(z, offset, cos))
            width = torch.linalg.vector_norm(c2 - c1, dim=-1)
            ok = (scores >= cfg.score_min) & (width < cfg.max_width) & (centre[:, 2] > 0)
            parts.append([t[ok] for t in (c1, c2, cos, scores, antipodal)])
        if parts:
            c1, c2, cos, scores, antipodal = (torch.cat(t) for t in zip(*parts, strict=True))
        else:
            c1 = c2 = cloud_m.new_zeros(0, 3)
            cos = scores = antipodal = cloud_m.new_zeros(0)
        centre, quat, _ = contacts_to_pose_torch(
            c1, c2, ordered_to_canonical_cos_torch(c1, c2, cos)
        )
        keep = nms(centre, quat, scores, cfg.nms_distance, cfg.nms_angle)
        return {
            "c1": c1[keep],
            "c2": c2[keep],
            "cos": cos[keep],
            "scores": scores[keep],
            "antipodal": antipodal[keep],
            "n_proposals": n_proposals,
            "n_scored": len(proposals),
            "n_capped": n_proposals - len(proposals),
        }


def _masked_bce(logits: Tensor, labels: Tensor, mask: Tensor) -> Tensor:
    if not mask.any():
        return logits.sum() * 0.0
    return F.binary_cross_entropy_with_logits(logits[mask], labels[mask].to(logits.dtype))


def _accuracy(logits: Tensor, labels: Tensor, mask: Tensor) -> Tensor:
    if not mask.any():
        return logits.new_tensor(float("nan"))
    return ((logits[mask] >= 0) == labels[mask].bool()).float().mean()


def gpnet_loss(
    out: dict[str, Tensor], batch: GPNetBatch, angle_weight: float = 0.01
) -> tuple[Tensor, dict[str, Tensor]]:
    """GPNet's loss of `GPNet.forward_train` output on its batch (REFERENCE.md):
    BCE(antipodal, every sampled proposal) + BCE(grasp classifier, every grasp sample)
    + angle_weight * angle + offset, with on the positive proposals
    angle = mean of min over the proposal's annotated cosines of (cos - cos+)^2, and
    offset = mean of w * |offset - offset+|^2 / 3 where the weight w is the antipodal
    probability, detached: "score-weighted" read as the authors' weighting of the pose error
    by the proposal's predicted score, so that proposals the classifier already rejects pull
    less on the pose head (the mean is over positives, not over the weights). Pass the net's
    cfg.angle_weight as angle_weight (the default is the authors' 0.01).

    Returns (total, parts) with parts (detached) antipodal, grasp, angle, offset (the loss
    terms), antipodal_acc, antipodal_recall (positives predicted positive), grasp_acc and
    positive_share (of the sampled proposals); a term without entries is 0 (an accuracy NaN).
    """
    logits = out["antipodal_logits"]
    real = batch.proposal_mask
    pos = batch.positive & real
    antipodal = _masked_bce(logits, batch.positive, real)
    grasp = _masked_bce(out["grasp_logits"], batch.grasp_label, batch.grasp_mask)
    err = (out["cos"][..., None] - batch.cos) ** 2
    err = err.masked_fill(~batch.cos_mask, float("inf")).amin(-1)  # (B, P)
    weight = torch.sigmoid(logits).detach()
    mse = ((out["offset"] - batch.offset) ** 2).mean(-1)
    zero = logits.sum() * 0.0
    angle = err[pos].mean() if pos.any() else zero
    offset = (weight * mse)[pos].mean() if pos.any() else zero
    total = antipodal + grasp + angle_weight * angle + offset
    parts = {
        "antipodal": antipodal,
        "grasp": grasp,
        "angle": angle,
        "offset": offset,
        "antipodal_acc": _accuracy(logits, batch.positive, real),
        "antipodal_recall": _accuracy(logits, batch.positive, pos),
        "grasp_acc": _accuracy(out["grasp_logits"], batch.grasp_label, batch.grasp_mask),
        "positive_share": pos.sum() / real.sum().clamp_min(1),
    }
    return total, {k: v.detach() for k, v in parts.items()}
