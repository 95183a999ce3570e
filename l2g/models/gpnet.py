"""GPNet's grasp proposals (REFERENCE.md, "GPNet details (code)"), in metres, table frame;
the authors' code (Gorilla-Lab-SCUT/GPNet at a1ce427, trained with --tanh --grid) is the
reference where it and the paper differ.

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
- Contacts at training: each annotated grasp is given to the cloud point nearest its nearer
  contact, within 3.5 mm (`assign_contacts`). Proposals are formed at every cloud point, as
  at test; a point without an annotated grasp gives negatives. (A deviation: the authors
  form them at the annotated points only, which on their ~10^5 candidates a shape leaves
  out the points without an antipodal grasp; on this suite's few thousand it leaves out
  most of the surface, and the antipodal head, never shown it, accepts proposals there:
  on three memorised views of a box, 69% of the top half of the decoded grasps succeeded
  against 94% with every point, tests/test_overfit.py.)
- Proposals: every (contact, cell) pair closer than 0.075 m (the authors' test-time
  --grid_th; at training they pair every cell with every annotated contact, but a cell
  farther than 0.075 m is never proposed at test, so it is not trained on here).
- Local region of a proposal (contact c, cell g): the first 100 cloud points p (in cloud
  order) with |p - c| (1 + |cos angle(c - g, p - c)|) < 0.011 m.
- Labels (tools/proposal.py:331-371): a proposal is antipodal-positive when g lies within the
  cell radius of the centre of an annotated pair at its contact, successful or not; its
  pose targets (offset (g - centre) / radius, the pair's successful pitches) count only
  where the pair succeeded. Each step draws train_proposals of a view's proposals: a quarter
  at successful pairs, a quarter at failed ones, half negative (the authors' 1000 / 1000 /
  2000 of 4000), and grasp_samples annotated grasps, 30% successful, for the classifier.
- NMS at inference: greedily by score, a grasp suppresses the lower-scored ones whose centre
  is within 0.04 m and whose rotation is within 60 degrees (both finger orders).

The network (`GPNet`, `GPNetConfig`): the shared encoder on the cloud in the normalised frame
(`l2g.models.geometry.NORMALISE`), a max-pooled point network over each proposal's local region
(`RegionNetwork`) with features of the absolute cell centre added (the authors' gridFeat),
the antipodal classifier and the pose head on it, and the grasp classifier on its own region
network over the region at the grasp's own centre, with features of that absolute centre and
the cosine added (the authors' gridAngleFeat): at training the annotated grasp's, at test
the decoded one's, so that it scores the grasp that will be executed. Training data per
view: `training_targets`, batched by `collate_targets`; the loss `gpnet_loss`; inference
`GPNet.predict`. Geometry stays in metres throughout; the conversion to the normalised frame
happens only at the network's inputs.
"""

from __future__ import annotations

from itertools import pairwise

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from l2g.distributed import Ranks, rank_part
from l2g.models.encoders import build_encoder
from l2g.models.geometry import (
    contacts_to_pose_torch,
    denormalise_points,
    normalise_points,
    ordered_to_canonical_cos_torch,
)
from l2g.models.gpnet_proposals import (
    LOCAL_DISTANCE,
    PREDICT_CHUNK,
    PROPOSAL_DISTANCE,
    REGION_CHUNK,
    GPNetConfig,
    Proposals,
    cap_proposals,
    grasp_from_proposal,
    local_regions,
    make_proposals,
    nms,
    region_candidates,
    test_cells,
    trim_regions,
)
from l2g.models.gpnet_targets import GPNetBatch, _numpy_rng
from l2g.models.pointnet2 import gather_points

# --------------------------------------------------------------------------------------------
# The network, its training targets, loss and inference.
# --------------------------------------------------------------------------------------------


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
    """The local-region feature of proposals (contact c, centre g: a cell's or a grasp's),
    metres: max over the region's points j of
    ReLU(W_f f_j + W_p (p_j - c) / LOCAL_DISTANCE + W_g (g - c) / PROPOSAL_DISTANCE + a + b),
    f_j the encoder's features of point p_j and a (width,) a feature of the proposal added to
    every point (the authors add their gridFeat / gridAngleFeat to each region point's
    feature).

    A point network with one hidden layer shared by the region's points, max-pooled (the
    relative coordinates scaled to about [-1, 1]: regions span 11 mm, cells lie within 75 mm).
    Computed exactly in the cheap form max_j ReLU(a_j + e) = ReLU(max_j a_j + e) (ReLU is
    monotone) with a_j = W_f f_j + W_p p_j / LOCAL_DISTANCE once per cloud point
    (`point_terms`) and e = W_g (g - c) / PROPOSAL_DISTANCE - W_p c / LOCAL_DISTANCE + a + b
    once per proposal, so no (proposal, region point, width) tensor is differentiated."""

    def __init__(self, point_dim: int, width: int) -> None:
        super().__init__()
        self.feature = nn.Linear(point_dim, width)
        self.point = nn.Linear(3, width, bias=False)
        self.cell = nn.Linear(3, width, bias=False)

    def point_terms(self, features: Tensor, cloud_m: Tensor) -> Tensor:
        """features: (B, N, C), cloud_m: (B, N, 3) -> a: (B, N, width)."""
        return self.feature(features) + self.point(cloud_m / LOCAL_DISTANCE)

    def forward(
        self,
        terms: Tensor,
        contact_m: Tensor,
        centre_m: Tensor,
        index: Tensor,
        valid: Tensor,
        added: Tensor | None = None,
    ) -> Tensor:
        """terms: (B, N, width) from `point_terms`; contact_m, centre_m: (B, P, 3); index,
        valid: (B, P, k) the regions; added: (B, P, width) or None -> (B, P, width)."""
        e = self.cell((centre_m - contact_m) / PROPOSAL_DISTANCE) - self.point(
            contact_m / LOCAL_DISTANCE
        )
        if added is not None:
            e = e + added
        return torch.relu(region_max(terms, index, valid) + e)


def _mlp(dims: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(pairwise(dims)):
        layers.append(nn.Linear(a, b))
        if i < len(dims) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class GPNet(nn.Module):
    """Encoder + the proposals' region network, antipodal classifier and pose head + the
    grasp classifier's region network and head.

    The encoder sees the cloud in L2G's normalised frame (`l2g.models.geometry.NORMALISE`);
    all proposal geometry (regions, offsets, widths, NMS) is in metres, table frame.
    A proposal's feature z = ReLU(W [region feature, contact's encoder feature] + b)
    (cfg.region_width), its region feature with cell_feature(g) added (g the absolute cell
    centre, normalised frame; the authors' gridFeat); on z the antipodal logit
    (width -> width -> 1) and the pose head's two branches: the centre offset in cell radii
    (width -> width -> 3, tanh) and the pitch cosine relative to the order contact -> second
    contact (width -> width -> 1, tanh). A grasp (contact c, centre x, cosine) is scored on
    the region at (c, x) by its own region network, with grasp_feature([x, cos]) added (the
    authors' gridAngleFeat), and its own trunk and head (width -> width -> 1). Hidden layers
    ReLU; the global feature is not used.
    """

    def __init__(self, cfg: GPNetConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or GPNetConfig()
        c, h = cfg.encoder.point_dim, cfg.region_width
        self.encoder = build_encoder(cfg.encoder)
        self.region = RegionNetwork(c, h)
        self.cell_feature = _mlp([3, h, h])
        self.trunk = nn.Sequential(nn.Linear(h + c, h), nn.ReLU())
        self.antipodal = _mlp([h, h, 1])
        self.offset = _mlp([h, h, 3])
        self.angle = _mlp([h, h, 1])
        self.grasp_region = RegionNetwork(c, h)
        self.grasp_feature = _mlp([4, h, h])
        self.grasp_trunk = nn.Sequential(nn.Linear(h + c, h), nn.ReLU())
        self.grasp = _mlp([h, h, 1])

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
        """(B, P, region_width) features z of the proposals contact (B, P) long, cell centre
        (B, P, 3) m with regions index, valid (B, P, k)."""
        contact_m = gather_points(cloud_m, contact)
        added = self.cell_feature(normalise_points(centre))
        region = self.region(terms, contact_m, centre, index, valid, added)
        return self.trunk(torch.cat([region, gather_points(features, contact)], dim=-1))

    def _pose(self, z: Tensor) -> tuple[Tensor, Tensor]:
        return torch.tanh(self.offset(z)), torch.tanh(self.angle(z))[..., 0]

    def _grasp_logits(
        self,
        features: Tensor,
        terms: Tensor,
        cloud_m: Tensor,
        contact: Tensor,
        centre: Tensor,
        cos: Tensor,
        index: Tensor,
        valid: Tensor,
    ) -> Tensor:
        """(B, G) logits of the grasps (contact (B, G) long, centre (B, G, 3) m, cos (B, G))
        on their regions index, valid (B, G, k) at their own centres; terms: the grasp
        region network's `point_terms`."""
        contact_m = gather_points(cloud_m, contact)
        added = self.grasp_feature(torch.cat([normalise_points(centre), cos[..., None]], -1))
        region = self.grasp_region(terms, contact_m, centre, index, valid, added)
        z = self.grasp_trunk(torch.cat([region, gather_points(features, contact)], dim=-1))
        return self.grasp(z)[..., 0]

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
        grasp sample (the annotated grasp scored on the region at its own centre)."""
        if cloud_n.dim() != 3 or cloud_n.shape[-1] != 3:
            raise ValueError(
                f"GPNet: the cloud must have shape (B, N, 3), got {tuple(cloud_n.shape)}"
            )
        features, _ = self.encoder(cloud_n, indices) if encoded is None else encoded
        cloud_m = denormalise_points(cloud_n)
        z = self._proposal_features(
            features,
            self.region.point_terms(features, cloud_m),
            cloud_m,
            batch.contact,
            batch.centre,
            batch.region_index,
            batch.region_valid,
        )
        offset, cos = self._pose(z)
        grasp_logits = self._grasp_logits(
            features,
            self.grasp_region.point_terms(features, cloud_m),
            cloud_m,
            batch.grasp_contact,
            batch.grasp_centre,
            batch.grasp_cos,
            batch.grasp_index,
            batch.grasp_valid,
        )
        return {
            "antipodal_logits": self.antipodal(z)[..., 0],
            "offset": offset,
            "cos": cos,
            "grasp_logits": grasp_logits,
        }

    @torch.no_grad()
    def proposal_outputs(
        self, cloud_m: Tensor, proposals: Proposals, encoded: Tensor | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """The antipodal probabilities (P,), offsets (P, 3) and cosines (P,) of proposals on
        one cloud_m (N, 3), metres; encoded: its encoder's point features (1, N, C) when
        computed beforehand (a frozen encoder's)."""
        cloud_b = cloud_m[None]
        features = self.encoder(normalise_points(cloud_b))[0] if encoded is None else encoded
        terms = self.region.point_terms(features, cloud_b)
        regions = region_candidates(cloud_m)
        parts = []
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
            parts.append((torch.sigmoid(self.antipodal(z)[..., 0]), *self._pose(z)))
        if not parts:
            return cloud_m.new_zeros(0), cloud_m.new_zeros(0, 3), cloud_m.new_zeros(0)
        antipodal, offset, cos = (torch.cat(t) for t in zip(*parts, strict=True))
        return antipodal, offset, cos

    @torch.no_grad()
    def score_grasps(self, cloud_m: Tensor, contact: Tensor, centre: Tensor, cos: Tensor) -> Tensor:
        """The grasp classifier's probabilities of grasps on one cloud_m (N, 3), metres:
        contact (G,) long cloud indices, centre (G, 3) m, cos (G,) relative to the order
        contact -> second contact; each scored on the region at its own centre."""
        cloud_b = cloud_m[None]
        features, _ = self.encoder(normalise_points(cloud_b))
        terms = self.grasp_region.point_terms(features, cloud_b)
        regions = region_candidates(cloud_m)
        return self._score_decoded(features, terms, cloud_m, regions, contact, centre, cos)

    def _score_decoded(
        self,
        features: Tensor,
        terms: Tensor,
        cloud_m: Tensor,
        regions: Tensor,
        contact: Tensor,
        centre: Tensor,
        cos: Tensor,
    ) -> Tensor:
        grasps = Proposals(contact, torch.zeros_like(contact), centre)
        index, valid = trim_regions(*local_regions(cloud_m, grasps, candidates=regions))
        logits = self._grasp_logits(
            features,
            terms,
            cloud_m[None],
            contact[None],
            centre[None],
            cos[None],
            index[None],
            valid[None],
        )
        return torch.sigmoid(logits[0])

    @torch.no_grad()
    def predict(
        self,
        cloud_m: Tensor,
        generator: torch.Generator,
        cap: int | None = None,
        suppress: bool = True,
    ) -> dict[str, Tensor | int]:
        """GPNet's inference on one cloud_m: (N, 3), metres, table frame
        (lib/gpnet.py:314-419, test.py).

        Cells `test_cells` (seeded by the generator), every proposal of `make_proposals`
        unless cap (default cfg.proposal_cap) > 0 draws at most that many (`cap_proposals`).
        In chunks of PREDICT_CHUNK proposals: regions, antipodal probability >= score_min
        kept, the pose head's grasp (`grasp_from_proposal`: centre = g - offset * radius,
        c2 = 2 centre - c1), scored by the grasp classifier on the region at that decoded
        centre. Kept: score >= score_min, width < max_width, centre z > 0; then `nms` on the
        canonical poses (suppress False: every kept grasp, sorted by score; diagnostics).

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
        grasp_terms = self.grasp_region.point_terms(features, cloud_b)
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
            if not len(sub):
                continue
            offset, cos = self._pose(z)
            c1 = cloud_m[sub.contact]
            centre, c2 = grasp_from_proposal(c1, sub.centre, offset)
            scores = self._score_decoded(
                features, grasp_terms, cloud_m, regions, sub.contact, centre, cos
            )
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
        if suppress:
            keep = nms(centre, quat, scores, cfg.nms_distance, cfg.nms_angle)
        else:
            keep = scores.argsort(descending=True, stable=True)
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


def angle_loss(cos: Tensor, targets: Tensor, mask: Tensor, epsilon: float = 0.01) -> Tensor:
    """The authors' multi-angle loss (loss.py) of predicted cosines cos (...,) against up to
    A annotated ones targets (..., A) with mask (..., A), M = mask.sum(-1) >= 1:
    (1 - epsilon (M + 1) / M) min_a (cos - t_a)^2 + (epsilon / M) sum_a (cos - t_a)^2, the
    minimum and the sum over the real targets. -> (...,)."""
    diff = (cos[..., None] - targets) ** 2
    m = mask.sum(-1).clamp_min(1).to(diff.dtype)
    nearest = diff.masked_fill(~mask, float("inf")).amin(-1)
    nearest = torch.where(mask.any(-1), nearest, torch.zeros_like(nearest))
    rest = (diff * mask).sum(-1)
    return (1.0 - epsilon * (m + 1.0) / m) * nearest + (epsilon / m) * rest


def gpnet_loss(
    out: dict[str, Tensor],
    batch: GPNetBatch,
    angle_weight: float = 0.01,
    ranks: Ranks | None = None,
) -> tuple[Tensor, dict[str, Tensor]]:
    """GPNet's loss of `GPNet.forward_train` output on its batch, the authors' (train.py:
    223-236): BCE(antipodal, every sampled proposal) + BCE(grasp classifier, every grasp
    sample) + angle_weight * angle + offset, where over the proposals at a successful pair
    (the ground-truth score, 1 there and 0 elsewhere) offset = the mean of the squared error
    SUMMED over x, y, z (in cell radii) and angle = the mean of `angle_loss`. Pass the net's
    cfg.angle_weight as angle_weight (the default is the authors' 0.01).

    Returns (total, parts) with parts (detached) antipodal, grasp, angle, offset (the loss
    terms), antipodal_acc, antipodal_recall (positives predicted positive),
    antipodal_precision (predicted positives that are), grasp_acc and positive_share (of the
    sampled proposals); a term without entries is 0 (a statistic NaN).

    ranks: a data-parallel step's processes (`l2g.distributed`). Each term and statistic is a
    mean over a number of entries that varies by view (real, positive or successful
    proposals, grasp samples); each process's is weighted by its share of the entries of all
    processes, so that the mean over processes is the mean over the whole batch.
    """
    logits = out["antipodal_logits"]
    real = batch.proposal_mask
    pos, good = batch.positive & real, batch.success & real
    said = (logits >= 0) & real
    n_real, n_pos, n_good = real.sum(), pos.sum(), good.sum()
    n_grasp = batch.grasp_mask.sum()
    antipodal = rank_part(_masked_bce(logits, batch.positive, real), n_real, ranks)
    grasp = _masked_bce(out["grasp_logits"], batch.grasp_label, batch.grasp_mask)
    grasp = rank_part(grasp, n_grasp, ranks)
    zero = logits.sum() * 0.0
    err = angle_loss(out["cos"], batch.cos, batch.cos_mask)
    sq = ((out["offset"] - batch.offset) ** 2).sum(-1)
    angle = rank_part(err[good].mean() if good.any() else zero, n_good, ranks)
    offset = rank_part(sq[good].mean() if good.any() else zero, n_good, ranks)
    total = antipodal + grasp + angle_weight * angle + offset
    parts = {
        "antipodal": antipodal,
        "grasp": grasp,
        "angle": angle,
        "offset": offset,
        "antipodal_acc": rank_part(_accuracy(logits, batch.positive, real), n_real, ranks),
        "antipodal_recall": rank_part(_accuracy(logits, batch.positive, pos), n_pos, ranks),
        "antipodal_precision": rank_part(
            _accuracy(logits, batch.positive, said), said.sum(), ranks
        ),
        "grasp_acc": rank_part(
            _accuracy(out["grasp_logits"], batch.grasp_label, batch.grasp_mask), n_grasp, ranks
        ),
        "positive_share": rank_part(n_pos / n_real.clamp_min(1), n_real, ranks),
    }
    return total, {k: v.detach() for k, v in parts.items()}
