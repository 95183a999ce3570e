"""GPNet's training data per view, as the authors' loader and proposal code build it
(dataset/grasp_dataset.py, tools/proposal.py): the view's annotated grasps given to their
nearest cloud points and its proposals formed and labelled once (`view_candidates`), each
step's draw of proposals and classifier grasps (`sample_targets`, `training_targets`), and
their batch (`collate_targets`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from l2g.models.gpnet_proposals import (
    MAX_ANGLES,
    GPNetConfig,
    Proposals,
    ProposalTargets,
    assign_contacts,
    local_regions,
    make_proposals,
    pair_table,
    proposal_targets,
    region_candidates,
    training_cells,
    trim_regions,
)


def _numpy_rng(generator: torch.Generator) -> np.random.Generator:
    """A numpy generator seeded from the torch one (the cell functions take numpy's)."""
    return np.random.default_rng(int(torch.randint(0, 2**62, (1,), generator=generator)))


def quotas(total: int, share: float, available: tuple[int, int]) -> tuple[int, int]:
    """How many of `total` draws go to two strata: round(total * share) and the rest, all of
    them to one stratum when the other has no entry (none when neither has)."""
    first = round(total * share)
    if available[0] == 0:
        first = 0
    elif available[1] == 0:
        first = total
    return (first, total - first) if any(available) else (0, 0)


def draw_stratum(pool: Tensor, quota: int, generator: torch.Generator) -> Tensor:
    """`quota` entries of pool (M,) long, as the authors' selectProposal and select_posi_nega:
    drawn without replacement when the pool is large enough, else the whole pool and
    random repeats to fill the quota (so that each stratum weighs its share in the mean)."""
    if quota == 0 or len(pool) == 0:
        return pool[:0]
    if len(pool) >= quota:
        return pool[torch.randperm(len(pool), generator=generator)[:quota].to(pool.device)]
    extra = torch.randint(len(pool), (quota - len(pool),), generator=generator)
    return torch.cat([pool, pool[extra.to(pool.device)]])


@dataclass
class ViewCandidates:
    """What one training view offers GPNet, computed once per view (metres, indices into the
    view's cloud). candidates: every proposal (cloud point, cell within reach);
    positive, success (P,) bool their labels (`ProposalTargets`); positive_index (Q,) long
    the positive ones, positive_targets their ProposalTargets (a negative's are 0).
    grasp_point (K,) long, grasp_centre (K, 3), grasp_cos (K,) (order-relative to the
    point's contact), grasp_label (K,) bool: the view's assigned annotated grasps, the grasp
    classifier's pool. regions: the cloud's `region_candidates` (int32)."""

    candidates: Proposals
    positive: Tensor
    success: Tensor
    positive_index: Tensor
    positive_targets: ProposalTargets
    grasp_point: Tensor
    grasp_centre: Tensor
    grasp_cos: Tensor
    grasp_label: Tensor
    regions: Tensor

    def targets(self, pick: Tensor) -> ProposalTargets:
        """The ProposalTargets of candidates pick (M,) long."""
        p, device = len(pick), pick.device
        slot = torch.full((len(self.positive),), -1, dtype=torch.long, device=device)
        slot[self.positive_index] = torch.arange(len(self.positive_index), device=device)
        rows = slot[pick]
        hit = rows >= 0
        t = self.positive_targets
        out = ProposalTargets(
            positive=self.positive[pick],
            success=self.success[pick],
            offset=torch.zeros(p, 3, device=device),
            cos=torch.zeros(p, MAX_ANGLES, device=device),
            cos_mask=torch.zeros(p, MAX_ANGLES, dtype=torch.bool, device=device),
        )
        out.offset[hit] = t.offset[rows[hit]].to(out.offset)
        out.cos[hit] = t.cos[rows[hit]].to(out.cos)
        out.cos_mask[hit] = t.cos_mask[rows[hit]]
        return out


def view_candidates(
    cloud_m: Tensor,
    box_low: np.ndarray | Tensor,
    box_high: np.ndarray | Tensor,
    c1: Tensor,
    c2: Tensor,
    cos: Tensor,
    label: Tensor,
    candidate: Tensor,
    cfg: GPNetConfig,
    rng: np.random.Generator,
) -> ViewCandidates:
    """The labelled proposals and the classifier's pool of one view (`ViewCandidates`);
    arguments as `training_targets`, rng draws the training cells."""
    device = cloud_m.device
    low, high = (
        np.asarray(b.detach().cpu() if isinstance(b, Tensor) else b, dtype=np.float64)
        for b in (box_low, box_high)
    )
    entries, point = assign_contacts(cloud_m, c1, candidate.long(), cfg.visible)
    label = label.bool()
    table = pair_table(point, c1[entries], c2[entries], cos[entries], label[entries], MAX_ANGLES)
    cells = torch.as_tensor(training_cells(low, high, rng), device=device)
    proposals = make_proposals(cloud_m, cells)
    labels = proposal_targets(proposals, table)
    index = labels.positive.nonzero()[:, 0]
    return ViewCandidates(
        candidates=proposals,
        positive=labels.positive,
        success=labels.success,
        positive_index=index,
        positive_targets=ProposalTargets(
            *(getattr(labels, f)[index] for f in ("positive", "success", "offset", "cos")),
            cos_mask=labels.cos_mask[index],
        ),
        grasp_point=point,
        grasp_centre=0.5 * (c1[entries] + c2[entries]),
        grasp_cos=cos[entries],
        grasp_label=label[entries],
        regions=region_candidates(cloud_m).int(),
    )


@dataclass
class GPNetTargets:
    """The training data of one view's draw (metres, table frame; indices into its cloud).

    proposals: P sampled (contact, cell) pairs; region_index, region_valid: (P, LOCAL_POINTS)
    their local regions (`local_regions`); targets: their `ProposalTargets`.
    grasp_contact (S,) long, grasp_centre (S, 3): the grasp classifier's samples, annotated
    grasps on their cloud points; grasp_index, grasp_valid (S, LOCAL_POINTS) their local
    regions, taken at the grasp's own centre; grasp_cos (S,), grasp_label (S,) float in
    {0, 1}. n_candidates, n_positive_candidates: the view's proposals before sampling, and
    how many of them were positive."""

    proposals: Proposals
    region_index: Tensor
    region_valid: Tensor
    targets: ProposalTargets
    grasp_contact: Tensor
    grasp_centre: Tensor
    grasp_index: Tensor
    grasp_valid: Tensor
    grasp_cos: Tensor
    grasp_label: Tensor
    n_candidates: int
    n_positive_candidates: int


def sample_targets(
    cloud_m: Tensor, view: ViewCandidates, cfg: GPNetConfig, generator: torch.Generator
) -> GPNetTargets:
    """One training draw of a view (`training_targets`' second half), deterministic given
    the generator: cfg.train_proposals of its candidates in three strata (antipodal-positive
    at a successful pair, antipodal-positive at a failed one, negative; `quotas` of
    positive_share and success_share) and cfg.grasp_samples of its assigned grasps
    (grasp_positive_share successful), each stratum by `draw_stratum`; with their regions."""
    dtype = cloud_m.dtype
    success = view.success
    failed = view.positive & ~success
    n_pos, n_neg = quotas(
        cfg.train_proposals,
        cfg.positive_share,
        (int(view.positive.sum()), int((~view.positive).sum())),
    )
    n_succ, n_fail = quotas(n_pos, cfg.success_share, (int(success.sum()), int(failed.sum())))
    pick = torch.cat(
        [
            draw_stratum(success.nonzero()[:, 0], n_succ, generator),
            draw_stratum(failed.nonzero()[:, 0], n_fail, generator),
            draw_stratum((~view.positive).nonzero()[:, 0], n_neg, generator),
        ]
    )
    proposals = view.candidates.subset(pick)
    label = view.grasp_label
    n_good, n_bad = quotas(
        cfg.grasp_samples, cfg.grasp_positive_share, (int(label.sum()), int((~label).sum()))
    )
    chosen = torch.cat(
        [
            draw_stratum(label.nonzero()[:, 0], n_good, generator),
            draw_stratum((~label).nonzero()[:, 0], n_bad, generator),
        ]
    )
    grasp_contact, grasp_centre = view.grasp_point[chosen], view.grasp_centre[chosen].to(dtype)
    index, valid = local_regions(
        cloud_m,
        Proposals(
            torch.cat([proposals.contact, grasp_contact]),
            torch.cat([proposals.cell, torch.zeros_like(grasp_contact)]),
            torch.cat([proposals.centre, grasp_centre]),
        ),
        candidates=view.regions,
    )
    p = len(proposals)
    return GPNetTargets(
        proposals=proposals,
        region_index=index[:p],
        region_valid=valid[:p],
        targets=view.targets(pick),
        grasp_contact=grasp_contact,
        grasp_centre=grasp_centre,
        grasp_index=index[p:],
        grasp_valid=valid[p:],
        grasp_cos=view.grasp_cos[chosen].to(dtype),
        grasp_label=label[chosen].to(dtype),
        n_candidates=len(view.candidates),
        n_positive_candidates=int(view.positive.sum()),
    )


def training_targets(
    cloud_m: Tensor,
    box_low: np.ndarray | Tensor,
    box_high: np.ndarray | Tensor,
    c1: Tensor,
    c2: Tensor,
    cos: Tensor,
    label: Tensor,
    candidate: Tensor,
    cfg: GPNetConfig,
    generator: torch.Generator,
) -> GPNetTargets:
    """GPNet's training data for one view, deterministic given the generator. Metres:
    `view_candidates` (once per view in training) then `sample_targets` (each draw).

    cloud_m: (N, 3) the view's cloud; box_low, box_high: (3,) the object mesh's bounding box;
    c1, c2 (Q, 3), cos (Q,), label (Q,): the view's annotated grasps, successful or not, as
    entries in a contact order (c1 the first contact, the cosine relative to c1 -> c2; a
    grasp may be an entry in both orders); candidate (Q,) long: which grasp each entry is.

    Each grasp goes to the cloud point nearest its nearer contact, within cfg.visible
    (`assign_contacts`), with that contact as its first; the grasps of one contact pair
    are the pitches of one pair (`pair_table`). Proposals: `training_cells` (box) and every
    cloud point (`make_proposals`; l2g/models/gpnet.py says why not the assigned points
    only), labelled by `proposal_targets` (antipodal positive near any annotated pair at the
    contact, successful or not; a point without one gives negatives). The grasp
    classifier's pool: the assigned grasps, each on its point at its own centre, with its
    own pitch and outcome (the authors give a point's first centre and pitch the label "any
    of the pair's pitches succeeded")."""
    rng = _numpy_rng(generator)
    view = view_candidates(cloud_m, box_low, box_high, c1, c2, cos, label, candidate, cfg, rng)
    return sample_targets(cloud_m, view, cfg, generator)


@dataclass
class GPNetBatch:
    """B views' `GPNetTargets` padded to P proposals and S grasp samples; the masks say which
    entries are real (padding: contact 0, region the single point 0 marked invalid, zero
    targets). Proposal fields (B, P, ...): contact, centre (the cells', m), region_index,
    region_valid, positive, success, offset (B, P, 3), cos, cos_mask (B, P, MAX_ANGLES),
    proposal_mask. Grasp-sample fields (B, S, ...): grasp_contact, grasp_centre (the grasps'
    own, m), grasp_index, grasp_valid, grasp_cos, grasp_label, grasp_mask."""

    contact: Tensor
    centre: Tensor
    region_index: Tensor
    region_valid: Tensor
    positive: Tensor
    success: Tensor
    offset: Tensor
    cos: Tensor
    cos_mask: Tensor
    proposal_mask: Tensor
    grasp_contact: Tensor
    grasp_centre: Tensor
    grasp_index: Tensor
    grasp_valid: Tensor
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
    s = max(1, *(len(v.grasp_contact) for v in views))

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
    target = [v.targets for v in views]
    return GPNetBatch(
        contact=_pad_stack([v.proposals.contact for v in views], p),
        centre=_pad_stack([v.proposals.centre for v in views], p),
        region_index=region_index,
        region_valid=region_valid,
        positive=_pad_stack([t.positive for t in target], p),
        success=_pad_stack([t.success for t in target], p),
        offset=_pad_stack([t.offset for t in target], p),
        cos=_pad_stack([t.cos for t in target], p),
        cos_mask=_pad_stack([t.cos_mask for t in target], p),
        proposal_mask=mask([len(v.proposals) for v in views], p),
        grasp_contact=_pad_stack([v.grasp_contact for v in views], s),
        grasp_centre=_pad_stack([v.grasp_centre for v in views], s),
        grasp_index=grasp_index,
        grasp_valid=grasp_valid,
        grasp_cos=_pad_stack([v.grasp_cos for v in views], s),
        grasp_label=_pad_stack([v.grasp_label for v in views], s),
        grasp_mask=mask([len(v.grasp_contact) for v in views], s),
    )
