"""L2G training losses (REFERENCE.md, "L2G details (code)").

Every loss is computed in the authors' normalised, anisotropically scaled frame (x, y divided
by 0.11 m, z by 0.22 m; `l2g.models.geometry`), as in their code: distances are in normalised
units, sigma in squared normalised units, and quaternions are those of the frames built from
the normalised contacts. Metres appear only at test time.

L = alpha * L_cc + sigma + (L_centre + lam * L_quat) + BCE, alpha = 10, lam = 0.1, plus, where
the classifier also scores the predicted grasps (`prediction_labels`), beta * BCE_pred.
The labels of predicted grasps are the one exception to the normalised frame: they are decided
in metres, on the poses the simulator would get.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from l2g.distributed import Ranks, global_mean
from l2g.models.geometry import (
    contacts_to_pose_torch,
    denormalise_points,
    finger_swap_torch,
    ordered_to_canonical_cos_torch,
    symmetric_quat_dots,
)
from l2g.models.pointnet2 import square_distances


def _pad(targets: list[Tensor]) -> tuple[Tensor, Tensor]:
    """A list of (T_b, 3) -> padded (B, T, 3) and mask (B, T) bool."""
    t = max(x.shape[0] for x in targets)
    ref = targets[0]
    padded = ref.new_zeros(len(targets), t, 3)
    mask = torch.zeros(len(targets), t, dtype=torch.bool, device=ref.device)
    for b, x in enumerate(targets):
        padded[b, : x.shape[0]] = x
        mask[b, : x.shape[0]] = True
    return padded, mask


def closeness_coverage_loss(
    sampled: Tensor, targets: Tensor | list[Tensor], mask: Tensor | None = None
) -> Tensor:
    """SampleNet's simplification loss on the pre-projection points, normalised frame.

    sampled: (B, M, 3); targets: a list of (T_b, 3) or padded (B, T, 3) with mask (B, T) bool
    (None: all valid). With squared nearest-neighbour distances, as SampleNet:
    mean_s min_t |s - t|^2 + mean_t min_s |t - s|^2 + max_s min_t |s - t|^2, per cloud, then
    averaged over the batch. Every cloud needs at least one target.
    """
    if isinstance(targets, list):
        targets, mask = _pad(targets)
    if mask is None:
        mask = torch.ones(targets.shape[:2], dtype=torch.bool, device=targets.device)
    counts = mask.sum(-1)
    if (counts == 0).any():
        raise ValueError(
            "closeness_coverage_loss: a cloud has no sampling targets; drop such views from "
            "the training set"
        )
    d2 = square_distances(sampled, targets)  # (B, M, T)
    to_target = d2.masked_fill(~mask[:, None, :], float("inf")).amin(-1)  # (B, M)
    to_sample = d2.amin(1).masked_fill(~mask, 0.0)  # (B, T)
    closeness = to_target.mean(-1) + to_target.amax(-1)
    coverage = to_sample.sum(-1) / counts
    return (closeness + coverage).mean()


def projection_loss(sigma: Tensor) -> Tensor:
    """SampleNet's projection loss: the temperature sigma itself (squared normalised units)."""
    return sigma


def quat_angle(q1: Tensor, q2: Tensor) -> Tensor:
    """arccos(|<q1, q2>|) of (..., 4) unit quaternions -> (...,) radians (half the rotation
    angle), computed as 2 atan2(|q1 - s q2|, |q1 + s q2|) with s = sign <q1, q2>: the same
    value, exactly 0 for equal rotations, with a finite gradient there (arccos has none)."""
    s = torch.where((q1 * q2).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(q1)
    a = torch.linalg.vector_norm(q1 - s * q2, dim=-1)
    b = torch.linalg.vector_norm(q1 + s * q2, dim=-1)
    return 2.0 * torch.atan2(a, b)


TIE_D2 = 1e-10  # squared normalised units: first contacts this close count as the same point


def regression_loss(
    pred_c1: Tensor,
    pred_c2: Tensor,
    pred_cos: Tensor,
    pos_c1: Tensor,
    pos_c2: Tensor,
    pos_cos: Tensor,
    pos_mask: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Grasp regression loss, normalised frame -> (L_centre, L_quat).

    pred_c1, pred_c2: (B, M, 3), pred_cos: (B, M) the predicted grasps; pos_c1, pos_c2:
    (B, P, 3), pos_cos: (B, P), pos_mask: (B, P) bool (None: all valid) the positive
    annotations. Cosines are relative to the given contact order
    (`l2g.grasp.ordered_to_canonical_cos`), for predictions and annotations alike. Each
    prediction is matched to the positive whose first contact, in either
    contact order, is nearest to pred_c1; where several positives share that contact (the
    pitches of one contact pair), to the one nearest in rotation to the prediction, so that
    the regressor may settle on any of a contact's successful pitches instead of being pulled
    to their mean by an arbitrary pick. L_centre = mean |centre - centre+| (normalised
    units); L_quat = mean arccos(|<q, q+>|) (radians) with the quaternions of
    `contacts_to_pose_torch`, the smaller over the two finger orders of q+ (as the metrics):
    the canonical closing axis of a near-horizontal grasp flips with the sign of a hair of
    height between its contacts, which turns the authors' loss into a near-constant pi / 2
    on most grasps of boxes and cylinders.
    """
    centre, quat, gt_centre, gt_quat = match_positives(
        pred_c1, pred_c2, pred_cos, pos_c1, pos_c2, pos_cos, pos_mask
    )
    l_centre = torch.linalg.vector_norm(centre - gt_centre, dim=-1).mean()
    l_quat = torch.minimum(quat_angle(quat, gt_quat), quat_angle(quat, finger_swap_torch(gt_quat)))
    return l_centre, l_quat.mean()


def match_positives(
    pred_c1: Tensor,
    pred_c2: Tensor,
    pred_cos: Tensor,
    pos_c1: Tensor,
    pos_c2: Tensor,
    pos_cos: Tensor,
    pos_mask: Tensor | None = None,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """`regression_loss`'s match of each predicted grasp to a positive annotation (inputs as
    there, in any one frame): (centre (B, M, 3), quat (B, M, 4)) of the predictions and
    (centre, quat) of the matched positives, the poses of `contacts_to_pose_torch`."""
    if pos_mask is None:
        pos_mask = torch.ones(pos_c1.shape[:2], dtype=torch.bool, device=pos_c1.device)
    if not pos_mask.any(-1).all():
        raise ValueError("regression_loss: a cloud has no positive annotation")
    first = torch.cat([pos_c1, pos_c2], dim=1)  # (B, 2P, 3): both contact orders
    second = torch.cat([pos_c2, pos_c1], dim=1)
    cos = torch.cat([pos_cos, -pos_cos], dim=1)  # order-relative: the swap negates it
    mask = torch.cat([pos_mask, pos_mask], dim=1)
    d2 = square_distances(pred_c1.detach(), first).masked_fill(~mask[:, None, :], float("inf"))
    centre, quat, _ = contacts_to_pose_torch(
        pred_c1, pred_c2, ordered_to_canonical_cos_torch(pred_c1, pred_c2, pred_cos)
    )
    _, all_quat, _ = contacts_to_pose_torch(
        first, second, ordered_to_canonical_cos_torch(first, second, cos)
    )  # (B, 2P, 4)
    # Ties: the pitches of one contact pair share its first contact exactly; among the
    # positives at the nearest first contact take the one nearest in rotation.
    tied = d2 <= d2.amin(-1, keepdim=True) + TIE_D2
    q = quat.detach()
    dot = symmetric_quat_dots(q, all_quat)
    match = dot.masked_fill(~tied, -1.0).argmax(-1)  # (B, M)
    batch = torch.arange(match.shape[0], device=match.device)[:, None]
    gt_centre = 0.5 * (first[batch, match] + second[batch, match])
    return centre, quat, gt_centre, all_quat[batch, match]


def prediction_labels(
    pred_c1: Tensor,
    pred_c2: Tensor,
    pred_cos: Tensor,
    pos_c1: Tensor,
    pos_c2: Tensor,
    pos_cos: Tensor,
    pos_mask: Tensor | None,
    max_distance: float,
    max_angle: float,
) -> Tensor:
    """(B, M) bool: the predicted grasps within `max_distance` metres (centre) and `max_angle`
    radians (rotation, either finger order) of one and the same positive annotation.

    Inputs as `regression_loss` (normalised frame, order-relative cosines); the poses are
    rebuilt in metres, as the metrics and the simulator see them. This is the paper's form of
    L_class (the classifier scores the predicted grasps) with labels from the annotations; the
    thresholds are tighter than the rule metric's 25 mm / 30 degrees because the simulator is:
    on the validation objects, predictions within 10 mm / 15 degrees of a positive succeeded
    in 72% of the trials, those only within 25 mm / 30 degrees in 23% (README, deviations).
    """
    with torch.no_grad():
        c1, c2 = denormalise_points(pred_c1), denormalise_points(pred_c2)
        centre, quat, _ = contacts_to_pose_torch(
            c1, c2, ordered_to_canonical_cos_torch(c1, c2, pred_cos)
        )
        p1, p2 = denormalise_points(pos_c1), denormalise_points(pos_c2)
        p_centre, p_quat, _ = contacts_to_pose_torch(
            p1, p2, ordered_to_canonical_cos_torch(p1, p2, pos_cos)
        )
        near = square_distances(centre, p_centre) <= max_distance**2  # (B, M, P)
        dot = symmetric_quat_dots(quat, p_quat)
        close = 2.0 * torch.acos(dot.clamp(max=1.0)) <= max_angle
        match = near & close
        if pos_mask is not None:
            match &= pos_mask[:, None, :]
        return match.any(-1)


def classification_loss(
    logits: Tensor, labels: Tensor, share: float | None = None, ranks: Ranks | None = None
) -> Tensor:
    """Binary cross-entropy of the classifier logits (B, G) against labels (B, G) in {0, 1}.

    share: None, the plain mean; else the labels are reweighted so that the positives weigh
    `share` of the total (where there are both classes), the prior of the annotated grasps the
    classifier also learns from, so that its 0.5 threshold means the same on both. ranks: a
    data-parallel step's processes (`l2g.distributed`), whose labels share the positive
    share (the batch's, not each process's)."""
    labels = labels.to(logits.dtype)
    if share is None:
        return F.binary_cross_entropy_with_logits(logits, labels)
    observed = global_mean(labels, ranks)
    if observed.item() in (0.0, 1.0):
        return F.binary_cross_entropy_with_logits(logits, labels)
    weight = torch.where(labels > 0.5, share / observed, (1.0 - share) / (1.0 - observed))
    return F.binary_cross_entropy_with_logits(logits, labels, weight=weight)


def l2g_loss(
    out: dict[str, Tensor],
    batch: dict,
    alpha: float = 10.0,
    lam: float = 0.1,
    beta: float = 1.0,
    label_distance: float = 0.01,
    label_angle: float = 0.2617993877991494,
    label_share: float | None = None,
    projection: bool = True,
    ranks: Ranks | None = None,
) -> tuple[Tensor, dict[str, Tensor]]:
    """The total L2G loss of `L2GNet.forward_train` output and a batch, normalised frame.

    batch keys: sample_targets (list of (T_b, 3) or padded (B, T, 3)) with optional
    sample_mask (B, T); pos_c1, pos_c2 (B, P, 3), pos_cos (B, P), optional pos_mask (B, P);
    cls_labels (B, G). total = alpha * L_cc + sigma + (L_centre + lam * L_quat) + BCE, and
    + beta * BCE_pred where `out` holds pred_cls_logits (B, M), the classifier's scores of the
    predicted grasps, labelled by `prediction_labels` (label_distance m, label_angle rad) and
    reweighted to the positive share label_share (`classification_loss`).
    Returns (total, parts) with parts cc, sigma, centre, quat, bce (and bce_pred, pred_match:
    the share of predicted grasps labelled positive), detached.

    The sampling ablation (`L2GNet.cfg.variant`): projection False drops L_proj (no_proj;
    sigma is still reported); an output without "sampled" (fps, no_sample: no learned
    sampler) has neither L_cc nor L_proj.

    ranks: a data-parallel step's processes (`l2g.distributed`); every term is a mean over a
    fixed number of items per cloud but the reweighted BCE_pred, whose positive share is the
    whole batch's.
    """
    grasps = (out["projected"], out["pred_c2"], out["pred_cos"])
    positives = (batch["pos_c1"], batch["pos_c2"], batch["pos_cos"], batch.get("pos_mask"))
    centre, quat = regression_loss(*grasps, *positives)
    bce = classification_loss(out["cls_logits"], batch["cls_labels"])
    parts: dict[str, Tensor] = {}
    if "sampled" in out:
        cc = closeness_coverage_loss(
            out["sampled"], batch["sample_targets"], batch.get("sample_mask")
        )
        sigma = projection_loss(out["sigma"])
        total = alpha * cc + (sigma if projection else 0.0) + (centre + lam * quat) + bce
        parts.update(cc=cc, sigma=sigma)
    else:
        total = (centre + lam * quat) + bce
    parts.update(centre=centre, quat=quat, bce=bce)
    if "pred_cls_logits" in out:
        labels = prediction_labels(*grasps, *positives, label_distance, label_angle)
        bce_pred = classification_loss(out["pred_cls_logits"], labels, label_share, ranks)
        total = total + beta * bce_pred
        parts["bce_pred"] = bce_pred
        parts["pred_match"] = labels.float().mean()
    return total, {k: v.detach() for k, v in parts.items()}
