"""L2G: sample contact points from a cloud, regress a grasp at each, score the grasps.

The network of the paper's method section with the sizes of REFERENCE.md ("L2G details
(code)"): a PointNet++ MSG encoder, a contact sampler on the global feature, SampleNet's soft
projection onto the cloud, a grasp regressor and a grasp classifier on the features of each
contact's nn nearest cloud points. Everything takes and returns points in the normalised frame
(`l2g.models.geometry.normalise_points`); the losses are in `l2g.training.losses`.

Shapes: B clouds of N points, M sampled contacts, G classifier grasps, C = encoder point_dim.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor, nn

from l2g.models.encoders import EncoderSpec, build_encoder
from l2g.models.pointnet2 import (
    PointNet2Config,
    PointNet2Indices,
    farthest_point_sample,
    gather_points,
    kaiming_init_,
    sample_centres,
    square_distances,
)

# The paper's sampling ablation, as variants of the one network (`L2GConfig.variant`):
# "full" L2G; "no_proj" the same without L_proj (the loss's sigma term; `uses_projection_loss`);
# "fps" farthest point sampling of m cloud points in place of the learned sampler; "no_sample"
# a grasp at every cloud point. The last two have no sampler, L_cc or L_proj.
VARIANTS = ("full", "no_sample", "fps", "no_proj")
LEARNED = ("full", "no_proj")  # the variants with the learned sampler and soft projection


@dataclass(frozen=True)
class L2GConfig:
    """L2G hyper-parameters; defaults are the paper's (REFERENCE.md).

    m: contacts sampled per cloud (500). nn: cloud points in each contact's neighbourhood (100;
    with much smaller clouds than the authors' ~10^4 points keep nn / N and m / N comparable).
    k: cloud points each sampled point is softly projected onto (10, SampleNet's). t_init: the
    projection temperature's initial value (1.0), sigma = max(t^2, sigma_floor) with
    sigma_floor 0.01, both in squared normalised units. variant: one of VARIANTS (the
    sampling ablation; "full" is L2G).

    neighbour_xyz: append each cloud point's normalised coordinates to its encoder features
    before the regressor and classifier gather them (C + 3 channels). The authors' encoder
    sees only coordinates relative to each ball's centre, so its features do not say where a
    point is; their regressor, which outputs the absolute second contact, has to infer it from
    context over ~98k steps. With a CPU budget of a few thousand steps that does not happen
    (the centre loss stays at half the object's width), so the CPU profiles switch it on;
    False is the authors' network (profiles/paper.yaml).
    """

    encoder: EncoderSpec = field(default_factory=PointNet2Config)
    m: int = 500
    nn: int = 100
    k: int = 10
    t_init: float = 1.0
    sigma_floor: float = 0.01
    neighbour_xyz: bool = False
    variant: str = "full"

    def __post_init__(self) -> None:
        for name in ("m", "nn", "k"):
            if getattr(self, name) < 1:
                raise ValueError(f"L2GConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.t_init <= 0 or self.sigma_floor <= 0:
            raise ValueError(
                f"L2GConfig.t_init ({self.t_init}) and sigma_floor ({self.sigma_floor}) must be > 0"
            )
        if self.variant not in VARIANTS:
            raise ValueError(f"L2GConfig.variant {self.variant!r} is not one of {VARIANTS}")


def _check_cloud(cloud: Tensor, need: int, what: str) -> None:
    if cloud.dim() != 3 or cloud.shape[-1] != 3:
        raise ValueError(f"L2GNet: the cloud must have shape (B, N, 3), got {tuple(cloud.shape)}")
    if cloud.shape[1] < need:
        raise ValueError(
            f"L2GNet: the cloud has {cloud.shape[1]} points, fewer than {what} = {need}; "
            "use a larger cloud or a smaller L2GConfig"
        )


def knn(query: Tensor, cloud: Tensor, k: int) -> Tensor:
    """Indices (B, M, k) long of the k nearest of cloud: (B, N, 3) to each of query: (B, M, 3),
    nearest first."""
    return square_distances(query, cloud).topk(k, dim=-1, largest=False, sorted=True).indices


class ContactSampler(nn.Module):
    """Global feature (B, global_dim) -> m points (B, m, 3) in the normalised frame:
    FC global_dim -> 256 -> 256 -> 256 -> 3m, ReLU between, linear output."""

    def __init__(self, global_dim: int, m: int) -> None:
        super().__init__()
        self.m = m
        self.mlp = nn.Sequential(
            nn.Linear(global_dim, 256),
            nn.ReLU(),
            nn.Linear(256, 256),
            nn.ReLU(),
            nn.Linear(256, 256),
            nn.ReLU(),
            nn.Linear(256, 3 * m),
        )

    def forward(self, global_feature: Tensor) -> Tensor:
        return self.mlp(global_feature).view(-1, self.m, 3)


class SoftProjection(nn.Module):
    """SampleNet's soft projection: each sampled point becomes the softmax(-d^2 / sigma)
    weighted mean of its k nearest cloud points, sigma = max(t^2, sigma_floor), t learnable.

    Gradients reach the sampled points through d^2 and t through sigma; the neighbour choice
    itself is index-valued.
    """

    def __init__(self, k: int, t_init: float, sigma_floor: float) -> None:
        super().__init__()
        self.k, self.sigma_floor = k, sigma_floor
        self.t = nn.Parameter(torch.tensor(float(t_init)))

    def sigma(self) -> Tensor:
        """The scalar temperature max(t^2, sigma_floor), squared normalised units."""
        return (self.t * self.t).clamp_min(self.sigma_floor)

    def forward(self, sampled: Tensor, cloud: Tensor) -> tuple[Tensor, Tensor]:
        """sampled: (B, M, 3), cloud: (B, N, 3) -> projected (B, M, 3) and sigma (scalar)."""
        neighbours = gather_points(cloud, knn(sampled, cloud, self.k))  # (B, M, k, 3)
        d2 = ((neighbours - sampled[:, :, None, :]) ** 2).sum(-1)
        sigma = self.sigma()
        weights = torch.softmax(-d2 / sigma, dim=-1)
        return (weights[..., None] * neighbours).sum(-2), sigma

    @staticmethod
    @torch.no_grad()
    def hard_project(sampled: Tensor, cloud: Tensor) -> list[Tensor]:
        """Inference: per cloud, the (M_b,) long indices of each sampled point's nearest cloud
        point, duplicates removed, in order of first occurrence (M_b <= M)."""
        nearest = knn(sampled, cloud, 1)[..., 0]  # (B, M)
        out = []
        for row in nearest:
            uniq, inverse = torch.unique(row, return_inverse=True)
            positions = torch.arange(row.numel(), device=row.device)
            first = torch.full_like(uniq, row.numel()).scatter_reduce(
                0, inverse, positions, reduce="amin"
            )
            out.append(uniq[first.argsort()])
        return out


def neighbourhood(contacts: Tensor, cloud: Tensor, point_features: Tensor, nn_: int) -> Tensor:
    """Features (B, M, nn, C) of the nn nearest cloud points (nearest first) to each contact.

    contacts: (B, M, 3), cloud: (B, N, 3), point_features: (B, N, C) (`L2GNet.point_features`).
    The gather is index-valued, so no gradient reaches the contacts through it; the regression
    loss reaches them through the predicted first contact.
    """
    return gather_points(point_features, knn(contacts, cloud, nn_))


class NeighbourhoodAggregate(nn.Module):
    """(B, M, nn, C) -> (B, M, C): a learned weighted sum over the nn neighbours and channels,
    the function of the authors' Conv2d(C, C, kernel_size=(1, nn)) (one output per contact),
    as a linear map of the flattened (nn * C) neighbourhood."""

    def __init__(self, channels: int, nn_: int) -> None:
        super().__init__()
        self.linear = nn.Linear(nn_ * channels, channels)

    def forward(self, feats: Tensor) -> Tensor:
        return self.linear(feats.flatten(-2))


class GraspRegressor(nn.Module):
    """Neighbourhood features (B, M, nn, C) -> second contacts (B, M, 3) (tanh, absolute, in
    the normalised frame) and pitch cosines (B, M) (tanh), relative to the order (first
    contact, second contact) (`l2g.grasp.ordered_to_canonical_cos`: the dataset's canonical
    cosine jumps sign where the closing axis crosses the horizontal, this one does not).

    A learned weighted sum over the nn neighbours (the authors' Conv2d(C, C, kernel (1, nn)),
    computed as the equivalent linear map of the flattened neighbourhood, whose backward pass
    is several times faster on the CPU), C -> C,
    then the heads C -> 256 -> 3 and C -> 256 -> 1, ReLU between.
    """

    def __init__(self, channels: int, nn_: int) -> None:
        super().__init__()
        self.aggregate = NeighbourhoodAggregate(channels, nn_)
        self.trunk = nn.Sequential(nn.ReLU(), nn.Linear(channels, channels), nn.ReLU())
        self.c2_head = nn.Sequential(nn.Linear(channels, 256), nn.ReLU(), nn.Linear(256, 3))
        self.cos_head = nn.Sequential(nn.Linear(channels, 256), nn.ReLU(), nn.Linear(256, 1))

    def forward(self, feats: Tensor) -> tuple[Tensor, Tensor]:
        h = self.aggregate(feats)  # (B, M, C)
        h = self.trunk(h)
        return torch.tanh(self.c2_head(h)), torch.tanh(self.cos_head(h))[..., 0]


class GraspClassifier(nn.Module):
    """Grasp logits (B, G) from the neighbourhood features (B, G, nn, C) of the first contacts
    and the grasps' second contacts (B, G, 3) and cosines (B, G).

    (c2 ++ cos) -> 64 -> C (ReLU after each) is added to every neighbour's features,
    aggregated over the nn neighbours (`NeighbourhoodAggregate`), then C -> 512 -> 256 -> 1,
    ReLU between. Returns logits;
    `probabilities` applies the sigmoid (BCE is taken on the logits, for numerical stability).
    """

    def __init__(self, channels: int, nn_: int) -> None:
        super().__init__()
        self.embed = nn.Sequential(
            nn.Linear(4, 64), nn.ReLU(), nn.Linear(64, channels), nn.ReLU()
        )  # the authors' embedding ends in a ReLU too
        self.aggregate = NeighbourhoodAggregate(channels, nn_)
        self.head = nn.Sequential(
            nn.ReLU(),
            nn.Linear(channels, 512),
            nn.ReLU(),
            nn.Linear(512, 256),
            nn.ReLU(),
            nn.Linear(256, 1),
        )

    def forward(self, feats: Tensor, c2: Tensor, cos: Tensor) -> Tensor:
        grasp = self.embed(torch.cat([c2, cos[..., None]], dim=-1))  # (B, G, C)
        # aggregate(feats + grasp on every neighbour) without forming that (B, G, nn, C) sum:
        # the aggregate is linear, so the grasp term is grasp times the sum of its nn blocks
        weight = self.aggregate.linear.weight  # (C, nn * C)
        blocks = weight.view(weight.shape[0], -1, grasp.shape[-1]).sum(dim=1)  # (C, C)
        h = self.aggregate(feats) + grasp @ blocks.T  # (B, G, C)
        return self.head(h)[..., 0]

    @staticmethod
    def probabilities(logits: Tensor) -> Tensor:
        """Logits (...,) -> success probabilities (...,) in [0, 1]."""
        return torch.sigmoid(logits)


class L2GNet(nn.Module):
    """Encoder + contact sampler + soft projection + grasp regressor + grasp classifier."""

    def __init__(self, cfg: L2GConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or L2GConfig()
        c = cfg.encoder.point_dim + (3 if cfg.neighbour_xyz else 0)
        self.encoder = build_encoder(cfg.encoder)
        # fps and no_sample pick their contacts among the cloud points: no sampler (the
        # temperature stays, unused, so that every variant has the same parameter groups)
        self.sampler = ContactSampler(cfg.encoder.global_dim, cfg.m) if self.learned else None
        self.projection = SoftProjection(cfg.k, cfg.t_init, cfg.sigma_floor)
        self.regressor = GraspRegressor(c, cfg.nn)
        self.classifier = GraspClassifier(c, cfg.nn)
        for head in (self.sampler, self.regressor, self.classifier):  # as the authors' heads
            if head is not None:
                kaiming_init_(head)

    @property
    def learned(self) -> bool:
        """Whether the contacts come from the learned sampler (full, no_proj)."""
        return self.cfg.variant in LEARNED

    @property
    def uses_projection_loss(self) -> bool:
        """Whether the loss has L_proj (the learned sampler without the no_proj ablation)."""
        return self.cfg.variant == "full"

    def fixed_contacts(self, cloud: Tensor, start: Tensor | None = None) -> Tensor:
        """(B, m') long indices of the contacts of the fps / no_sample variants: m farthest
        points from `start` (B,) (default point 0), or every point of the cloud."""
        if self.cfg.variant == "fps":
            if start is None:  # from point 0: compiled on the CPU, the same points
                return sample_centres(cloud, self.cfg.m)
            return farthest_point_sample(cloud, self.cfg.m, start)
        if self.cfg.variant == "no_sample":
            b, n, _ = cloud.shape
            return torch.arange(n, device=cloud.device).expand(b, n)
        raise ValueError(f"variant {self.cfg.variant!r} samples its contacts with the network")

    def point_features(
        self,
        cloud: Tensor,
        indices: PointNet2Indices | None = None,
        encoded: tuple[Tensor, Tensor] | None = None,
    ) -> tuple[Tensor, Tensor]:
        """The per-point features the heads gather, (B, N, C) (C = point_dim, + 3 with
        neighbour_xyz), and the global feature (B, global_dim). `encoded`: the encoder's
        output for this cloud computed beforehand (a frozen encoder), used instead of it."""
        feats, global_feature = encoded if encoded is not None else self.encoder(cloud, indices)
        if self.cfg.neighbour_xyz:
            feats = torch.cat([feats, cloud], dim=-1)
        return feats, global_feature

    def forward_train(
        self,
        cloud: Tensor,
        gt_first_contacts: Tensor,
        gt_second: Tensor,
        gt_cos: Tensor,
        indices: PointNet2Indices | None = None,
        gt_neighbours: Tensor | None = None,
        classify_predictions: bool = False,
        encoded: tuple[Tensor, Tensor] | None = None,
        contacts: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """One training pass; all points in the normalised frame.

        cloud: (B, N, 3); gt_first_contacts, gt_second: (B, G, 3) and gt_cos: (B, G) the
        classifier's ground-truth grasps (as the authors' code, the classifier is trained on
        annotated grasps with features gathered at the annotated first contact). `indices`
        from `encoder.precompute(cloud)` may be passed, and `gt_neighbours` (B, G, nn) long, the
        nn nearest cloud points of each first contact, nearest first (they depend on the data
        only, so a data loader can find them with a k-d tree). Returns:
        sampled (B, M, 3) before projection, projected (B, M, 3), sigma (scalar), pred_c2
        (B, M, 3) and pred_cos (B, M) regressed at the projected contacts, cls_logits (B, G),
        and with `classify_predictions` pred_cls_logits (B, M): the classifier on the predicted
        grasps as at test time (their c2 and cos detached, so that its loss shapes the
        features and the classifier, not the regression).

        Variants fps and no_sample take their contacts (B, M') long indices into the cloud
        (`fixed_contacts`; no_sample trains on a random subset of its points each step, an
        unbiased estimate of the loss over every point): "projected" holds those points,
        "sampled" and "sigma" are absent (no L_cc, no L_proj).
        """
        _check_cloud(cloud, max(self.cfg.nn, self.cfg.k), "L2GConfig.nn and k")
        point_features, global_feature = self.point_features(cloud, indices, encoded)
        out: dict[str, Tensor] = {}
        if self.learned:
            sampled = self.sampler(global_feature)
            projected, sigma = self.projection(sampled, cloud)
            out.update(sampled=sampled, sigma=sigma)
        else:
            if contacts is None:
                raise ValueError(f"variant {self.cfg.variant!r}: pass the contacts")
            projected = gather_points(cloud, contacts)
        pred_feats = neighbourhood(projected, cloud, point_features, self.cfg.nn)
        pred_c2, pred_cos = self.regressor(pred_feats)
        if gt_neighbours is None:
            gt_neighbours = knn(gt_first_contacts, cloud, self.cfg.nn)
        gt_feats = gather_points(point_features, gt_neighbours)
        out.update(
            {
                "projected": projected,
                "pred_c2": pred_c2,
                "pred_cos": pred_cos,
                "cls_logits": self.classifier(gt_feats, gt_second, gt_cos),
            }
        )
        if classify_predictions:
            out["pred_cls_logits"] = self.classifier(
                pred_feats, pred_c2.detach(), pred_cos.detach()
            )
        return out

    @torch.no_grad()
    def predict(
        self, cloud: Tensor, indices: PointNet2Indices | None = None
    ) -> list[dict[str, Tensor]]:
        """Inference on cloud: (B, N, 3), normalised frame. Per cloud a dict of M_b <= M grasps:
        indices (M_b,) long into the cloud of the hard-projected first contacts (unique), c1
        and c2 (M_b, 3), cos (M_b,) and scores (M_b,) in [0, 1]. No filtering or sorting.
        Variants fps and no_sample: the m farthest points from point 0, or every point."""
        _check_cloud(cloud, max(self.cfg.nn, self.cfg.k), "L2GConfig.nn and k")
        point_features, global_feature = self.point_features(cloud, indices)
        if self.learned:
            picks = SoftProjection.hard_project(self.sampler(global_feature), cloud)
        else:
            picks = list(self.fixed_contacts(cloud))
        out = []
        for b, idx in enumerate(picks):
            pts, feats = cloud[b : b + 1], point_features[b : b + 1]
            c1 = pts[:, idx]
            local = neighbourhood(c1, pts, feats, self.cfg.nn)
            c2, cos = self.regressor(local)
            scores = self.classifier.probabilities(self.classifier(local, c2, cos))
            out.append(
                {"indices": idx, "c1": c1[0], "c2": c2[0], "cos": cos[0], "scores": scores[0]}
            )
        return out
