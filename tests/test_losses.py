"""L2G losses on hand-built points and grasps (normalised frame), on the CPU."""

from __future__ import annotations

import math

import pytest
import torch

from l2g.training.losses import (
    classification_loss,
    closeness_coverage_loss,
    l2g_loss,
    prediction_labels,
    projection_loss,
    quat_angle,
    regression_loss,
)


def grid_targets() -> torch.Tensor:
    """27 points 0.5 apart: (1, 27, 3)."""
    axis = torch.arange(3.0) * 0.5
    return torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(1, -1, 3)


def test_closeness_coverage_zero_and_offset() -> None:
    targets = grid_targets()
    assert closeness_coverage_loss(targets.clone(), targets).item() == pytest.approx(0.0)
    for offset, expected in ((0.1, 0.03), (0.2, 0.12)):  # 3 terms of offset^2 each
        shifted = targets + torch.tensor([offset, 0.0, 0.0])
        assert closeness_coverage_loss(shifted, targets).item() == pytest.approx(expected)


def test_closeness_coverage_list_padding_and_max_term() -> None:
    targets = grid_targets()[0]
    sampled = targets[:5].clone()[None].repeat(2, 1, 1)
    sampled[1, 0] += torch.tensor([0.0, 0.0, 0.2])  # one outlier: mean 0.008 + max 0.04
    short = targets[:5]
    as_list = closeness_coverage_loss(sampled, [short, short])
    padded = torch.zeros(2, 27, 3)
    padded[:, :5] = short
    mask = torch.zeros(2, 27, dtype=torch.bool)
    mask[:, :5] = True
    torch.testing.assert_close(as_list, closeness_coverage_loss(sampled, padded, mask))
    # cloud 0: 0; cloud 1: closeness 0.04 / 5 + 0.04, coverage 0.04 / 5 (target 0 uncovered
    # by its own point, 0.2 away)
    assert as_list.item() == pytest.approx((0.008 + 0.04 + 0.008) / 2)
    with pytest.raises(ValueError, match="no sampling targets"):
        closeness_coverage_loss(sampled, padded, torch.zeros_like(mask))


def positives() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    c1 = torch.rand(2, 6, 3, generator=g, dtype=torch.float64)
    c2 = c1 + 0.3 * torch.rand(2, 6, 3, generator=g, dtype=torch.float64)
    return c1, c2, torch.rand(2, 6, generator=g, dtype=torch.float64) * 2 - 1


def test_regression_zero_for_perfect_prediction_either_order() -> None:
    c1, c2, cos = positives()
    pick = [4, 0, 2]
    for a, b, sign in ((c1, c2, 1.0), (c2, c1, -1.0)):  # the cosine is order-relative
        pred_c1 = a[:, pick].clone().requires_grad_()
        pred_c2 = b[:, pick].clone().requires_grad_()
        l_centre, l_quat = regression_loss(pred_c1, pred_c2, sign * cos[:, pick], c1, c2, cos)
        assert l_centre.item() == pytest.approx(0.0, abs=1e-12)
        assert l_quat.item() == pytest.approx(0.0, abs=1e-7)
        (l_centre + l_quat).backward()
        assert torch.isfinite(pred_c1.grad).all() and torch.isfinite(pred_c2.grad).all()
    l_centre, l_quat = regression_loss(c1, c2 + 0.05, cos, c1, c2, cos)
    assert l_centre.item() == pytest.approx(0.025 * math.sqrt(3))
    assert l_quat.item() > 0


def test_regression_hand_checked_angle_and_mask() -> None:
    c1 = torch.tensor([[[0.1, 0.2, 0.3]]], dtype=torch.float64)
    c2 = torch.tensor([[[0.4, -0.1, 0.5]]], dtype=torch.float64)
    # cos 1 -> Z = tY, cos 0 -> Z = tZ: a quarter turn about X, half-angle pi / 4
    l_centre, l_quat = regression_loss(
        c1,
        c2,
        torch.ones(1, 1, dtype=torch.float64),
        c1,
        c2,
        torch.zeros(1, 1, dtype=torch.float64),
    )
    assert l_centre.item() == pytest.approx(0.0)
    assert l_quat.item() == pytest.approx(math.pi / 4)
    # a masked positive nearer to the prediction is ignored
    pos_c1 = torch.cat([c1, c1 + 0.001], dim=1)
    pos_c2 = torch.cat([c2 + 1.0, c2 + 0.001], dim=1)
    pos_cos = torch.ones(1, 2, dtype=torch.float64)
    mask = torch.tensor([[False, True]])
    cos = torch.ones(1, 1, dtype=torch.float64)
    l_centre, l_quat = regression_loss(c1, c2, cos, pos_c1, pos_c2, pos_cos, mask)
    assert l_centre.item() == pytest.approx(0.001 * math.sqrt(3))
    assert l_quat.item() == pytest.approx(0.0, abs=1e-7)
    l_centre, _ = regression_loss(c1, c2, cos, pos_c1, pos_c2, pos_cos)
    assert l_centre.item() > 0.5


def test_regression_finger_symmetric_and_ties_by_rotation() -> None:
    d = torch.float64
    # a near-horizontal pair: its canonical closing axis flips with a hair of height
    c1 = torch.tensor([[[0.3, 0.0, 0.5]]], dtype=d)
    c2 = torch.tensor([[[-0.3, 0.0, 0.5 + 1e-6]]], dtype=d)
    flipped = torch.tensor([[[-0.3, 0.0, 0.5 - 1e-6]]], dtype=d)
    zero = torch.zeros(1, 1, dtype=d)
    _, l_quat = regression_loss(c1, flipped, zero, c1, c2, zero)
    # the same grasp, fingers swapped (up to the authors' 0.001 perturbation of an axis-aligned X)
    assert l_quat.item() == pytest.approx(0.0, abs=3e-3)
    # two positives share the first contact (two pitches of one pair): the prediction is
    # matched to the one nearest in rotation, not to the first listed
    pos_c1, pos_c2 = c1.repeat(1, 2, 1), c2.repeat(1, 2, 1)
    pos_cos = torch.tensor([[1.0, 0.0]], dtype=d)
    _, l_quat = regression_loss(c1, c2, zero, pos_c1, pos_c2, pos_cos)
    assert l_quat.item() == pytest.approx(0.0, abs=1e-7)
    _, l_quat = regression_loss(c1, c2, torch.ones(1, 1, dtype=d), pos_c1, pos_c2, pos_cos)
    assert l_quat.item() == pytest.approx(0.0, abs=1e-7)


def test_quat_angle_matches_arccos() -> None:
    q = torch.nn.functional.normalize(torch.randn(100, 4, dtype=torch.float64), dim=-1)
    p = torch.nn.functional.normalize(torch.randn(100, 4, dtype=torch.float64), dim=-1)
    ref = torch.arccos((q * p).sum(-1).abs())
    torch.testing.assert_close(quat_angle(q, p), ref)
    torch.testing.assert_close(quat_angle(q, -q), torch.zeros(100, dtype=torch.float64))


def test_classification_projection_and_total() -> None:
    logits = torch.tensor([[2.0, -1.0, 0.0]])
    labels = torch.tensor([[1, 0, 1]])
    p = torch.sigmoid(logits)
    manual = -(torch.log(p[0, 0]) + torch.log(1 - p[0, 1]) + torch.log(p[0, 2])) / 3
    torch.testing.assert_close(classification_loss(logits, labels), manual)
    sigma = torch.tensor(0.3)
    assert projection_loss(sigma) is sigma
    targets = grid_targets().float()
    c1, c2 = targets[:, :4], targets[:, 4:8]
    out = {
        "sampled": targets + torch.tensor([0.1, 0.0, 0.0]),
        "projected": c1,
        "sigma": sigma,
        "pred_c2": c2 + torch.tensor([0.0, 0.0, 0.02]),
        "pred_cos": torch.zeros(1, 4),
        "cls_logits": logits,
    }
    batch = {
        "sample_targets": targets,
        "pos_c1": c1,
        "pos_c2": c2,
        "pos_cos": torch.zeros(1, 4),
        "cls_labels": labels,
    }
    total, parts = l2g_loss(out, batch)
    expected = 10 * parts["cc"] + parts["sigma"] + parts["centre"] + 0.1 * parts["quat"]
    torch.testing.assert_close(total, expected + parts["bce"])
    assert parts["cc"].item() == pytest.approx(0.03)
    assert parts["centre"].item() == pytest.approx(0.01)


def test_prediction_labels_in_metres_finger_symmetric() -> None:
    d = torch.float64
    scale = torch.tensor([0.11, 0.11, 0.22], dtype=d)
    # one positive: contacts 60 mm apart along x at 50 mm height, straight down (cos 0)
    p1 = torch.tensor([[[0.03, 0.0, 0.05]]], dtype=d) / scale
    p2 = torch.tensor([[[-0.03, 0.0, 0.05]]], dtype=d) / scale
    zero = torch.zeros(1, 1, dtype=d)

    def label(c1_m, c2_m, cos, distance=0.01, angle_deg=15.0) -> bool:
        c1 = torch.tensor([[c1_m]], dtype=d) / scale
        c2 = torch.tensor([[c2_m]], dtype=d) / scale
        cos = torch.tensor([[cos]], dtype=d)
        out = prediction_labels(c1, c2, cos, p1, p2, zero, None, distance, math.radians(angle_deg))
        return bool(out[0, 0])

    assert label([0.03, 0.0, 0.05], [-0.03, 0.0, 0.05], 0.0)
    # the same grasp, fingers swapped: the contacts in the other order (order-relative cos)
    assert label([-0.03, 0.0, 0.05], [0.03, 0.0, 0.05], 0.0)
    # 8 mm higher (in metres, though z is scaled twice as much as x in the normalised frame)
    assert label([0.03, 0.0, 0.058], [-0.03, 0.0, 0.058], 0.0)
    assert not label([0.03, 0.0, 0.062], [-0.03, 0.0, 0.062], 0.0)
    # pitch 10 degrees off counts, 20 degrees off does not
    assert label([0.03, 0.0, 0.05], [-0.03, 0.0, 0.05], math.sin(math.radians(10)))
    assert not label([0.03, 0.0, 0.05], [-0.03, 0.0, 0.05], math.sin(math.radians(20)))
    # the looser thresholds of the rule metric take both
    assert label([0.03, 0.0, 0.062], [-0.03, 0.0, 0.062], 0.0, 0.025, 30.0)
    # a masked-out positive matches nothing
    c1, c2 = p1.clone(), p2.clone()
    mask = torch.zeros(1, 1, dtype=torch.bool)
    assert not prediction_labels(c1, c2, zero, p1, p2, zero, mask, 0.01, 0.3).any()


def test_total_with_the_predicted_grasps_term() -> None:
    targets = grid_targets().float()
    c1, c2 = targets[:, :4], targets[:, 4:8]
    out = {
        "sampled": targets.clone(),
        "projected": c1,
        "sigma": torch.tensor(0.01),
        "pred_c2": c2.clone(),
        "pred_cos": torch.zeros(1, 4),
        "cls_logits": torch.zeros(1, 3),
        "pred_cls_logits": torch.tensor([[3.0, 3.0, 3.0, 3.0]]),
    }
    batch = {
        "sample_targets": targets,
        "pos_c1": c1,
        "pos_c2": c2,
        "pos_cos": torch.zeros(1, 4),
        "cls_labels": torch.tensor([[1, 0, 1]]),
    }
    total, parts = l2g_loss(out, batch, beta=2.0)
    assert parts["pred_match"].item() == 1.0  # every prediction is its own positive
    torch.testing.assert_close(parts["bce_pred"], torch.nn.functional.softplus(torch.tensor(-3.0)))
    rest = 10 * parts["cc"] + parts["sigma"] + parts["centre"] + 0.1 * parts["quat"] + parts["bce"]
    torch.testing.assert_close(total, rest + 2.0 * parts["bce_pred"])


def test_classification_reweighted_to_a_positive_share() -> None:
    logits = torch.tensor([[1.0, -2.0, 0.5, 0.0]])
    labels = torch.tensor([[1, 0, 0, 0]])
    elem = torch.nn.functional.binary_cross_entropy_with_logits(
        logits, labels.float(), reduction="none"
    )[0]
    # 25% observed, 50% wanted: positives weigh 2, negatives 2/3; the weights average to 1
    manual = (2.0 * elem[0] + (2.0 / 3.0) * elem[1:].sum()) / 4
    torch.testing.assert_close(classification_loss(logits, labels, 0.5), manual)
    # a single class: nothing to reweight
    ones = torch.ones(1, 4, dtype=torch.long)
    torch.testing.assert_close(
        classification_loss(logits, ones, 0.3), classification_loss(logits, ones)
    )
