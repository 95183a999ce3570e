"""GPNet's training data per view: the view's proposals formed and labelled once
(`view_candidates`), each step's draw of proposals and annotated grasps (`sample_targets`,
`training_targets`), and their batch (`collate_targets`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from l2g.models.gpnet_proposals import (
    CELL_RADIUS,
    MAX_ANGLES,
    GPNetConfig,
    Proposals,
    ProposalTargets,
    grid_centres,
    local_regions,
    make_proposals,
    pair_pitches,
    proposal_targets,
    region_candidates,
    training_cells,
    trim_regions,
)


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
