"""Metrics on hand-built cases (REFERENCE.md, "Rule-based metrics") and the predictor's filters."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from l2g.config import ConfigError, EvaluateConfig, ModelConfig
from l2g.evaluation.evaluate import (
    Predictor,
    aggregate,
    choose_threshold,
    match_matrix,
    rule_metrics,
    sim_metrics,
    sim_subsample,
    threshold_grid,
)
from l2g.grasp import contacts_to_pose, finger_swap, quat_wxyz_to_matrix, top_count

DIST, ANGLE = 0.025, np.deg2rad(30.0)


def rot_z(deg: float) -> np.ndarray:
    """(4,) wxyz: a rotation about the world z axis."""
    h = np.deg2rad(deg) / 2
    return np.array([np.cos(h), 0.0, 0.0, np.sin(h)])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


POSITIVE_C = np.array([[0.0, 0.0, 0.05]])
POSITIVE_Q = np.array([[1.0, 0.0, 0.0, 0.0]])


def matches(centre, quat, symmetric=True) -> bool:
    m = match_matrix(
        np.asarray([centre]), np.asarray([quat]), POSITIVE_C, POSITIVE_Q, DIST, ANGLE, symmetric
    )
    return bool(m[0, 0])


def test_prediction_20mm_20deg_counts_30mm_does_not():
    assert matches([0.02, 0.0, 0.05], rot_z(20))
    assert not matches([0.03, 0.0, 0.05], rot_z(0))
    assert not matches([0.0, 0.0, 0.05], rot_z(31))  # angle alone fails
    assert not matches([0.025, 0.0, 0.05], rot_z(0))  # strict: exactly 25 mm is out


def test_finger_swapped_prediction_counts_only_in_symmetric_variant():
    swapped = finger_swap(POSITIVE_Q)[0]
    assert matches([0.0, 0.0, 0.05], swapped, symmetric=True)
    assert not matches([0.0, 0.0, 0.05], swapped, symmetric=False)
    assert matches([0.0, 0.0, 0.05], -POSITIVE_Q[0], symmetric=False)  # q and -q: one rotation


def test_one_and_the_same_positive_must_pass_both_tests():
    pos_c = np.array([[0.0, 0.0, 0.05], [0.1, 0.0, 0.05]])
    pos_q = np.array([rot_z(90), rot_z(0)])
    # near the first positive in distance, near the second in angle: no match
    m = match_matrix(
        np.array([[0.0, 0.0, 0.05]]), np.array([rot_z(0)]), pos_c, pos_q, DIST, ANGLE, True
    )
    assert not m.any()


def test_rule_success_and_coverage_by_hand():
    # 10 ranked predictions; the 1st and the 6th match positive 0, none matches positive 1 or 2
    match = np.zeros((10, 3), dtype=bool)
    match[0, 0] = match[5, 0] = True
    success, coverage = rule_metrics(match, (10, 30, 50, 100))
    assert success == {"10": 1.0, "30": pytest.approx(1 / 3), "50": 0.2, "100": 0.2}
    assert coverage == {"10": pytest.approx(1 / 3)} | {
        k: pytest.approx(1 / 3) for k in ("30", "50", "100")
    }
    match[9, 2] = True  # the last prediction covers positive 2 only at k = 100
    _, coverage = rule_metrics(match, (50, 100))
    assert coverage == {"50": pytest.approx(1 / 3), "100": pytest.approx(2 / 3)}


def test_top_count_rounding():
    assert top_count(0, 10) == 0
    assert top_count(5, 10) == 1  # max(1, int(0.5))
    assert top_count(100, 30) == 30
    assert top_count(7, 50) == 3


def test_sim_metrics_skip_unsimulated_and_subsample_strata():
    outcome = np.array([0, 0, 1, -1, 2, 0, -1, 3, 0, 5], dtype=np.int8)
    out = sim_metrics(outcome, (10, 50, 100))
    assert out["10"] == 1.0
    assert out["50"] == pytest.approx(2 / 4)  # top 5: 0 0 1 (-1) 2
    assert out["100"] == pytest.approx(4 / 8)
    assert np.isnan(sim_metrics(np.zeros(0, np.int8), (10,))["10"])
    rng = np.random.default_rng(0)
    assert np.array_equal(sim_subsample(5, 0, rng), np.arange(5))
    picks = sim_subsample(100, 10, rng)
    assert len(picks) == 10 and np.array_equal(picks // 10, np.arange(10))  # one per stratum


def _row(grasps: int, value: float, obj: str = "a") -> dict:
    metric = {"10": value}
    row = {"object": obj, "grasps": grasps, "random_candidate": 0.25, "inference_ms": 5.0}
    for name in (
        "sim_success",
        "rule_success",
        "rule_success_strict",
        "coverage",
        "coverage_strict",
    ):
        row[name] = metric
    return row


def test_views_without_grasps_left_out_and_counted_as_zero():
    rows = [_row(4, 1.0), _row(2, 0.5), _row(0, float("nan"))]
    out = aggregate(rows, (10,))
    assert out["views"] == 3 and out["views_without_grasps"] == 1
    assert out["sim_success"]["10"] == pytest.approx(0.75)
    assert out["counted_as_zero"]["sim_success"]["10"] == pytest.approx(0.5)
    assert out["random_candidate"] == {"success": 0.25, "views": 3}


def test_views_of_an_unannotated_shape_count_for_simulation_only():
    """A released shape without annotations (YCB-76 beyond YCB-8): its rule-based metrics
    are not measured (NaN, marked), so neither mean nor the counted-as-zero variant takes it."""
    rows = [_row(4, 1.0, "a"), _row(2, 0.5, "b")]
    for name in ("rule_success", "rule_success_strict", "coverage", "coverage_strict"):
        rows[1][name] = {"10": float("nan")}
    rows[1]["annotated"] = False
    out = aggregate(rows, (10,))
    assert out["sim_success"]["10"] == pytest.approx(0.75)
    assert out["counted_as_zero"]["sim_success"]["10"] == pytest.approx(0.75)
    assert out["rule_success"]["10"] == pytest.approx(1.0)
    assert out["counted_as_zero"]["rule_success"]["10"] == pytest.approx(1.0)  # not 0.5


def test_per_object_means():
    rows = [_row(4, 1.0, "a"), _row(2, 0.5, "a"), _row(0, float("nan"), "b"), _row(1, 0.0, "b")]
    objects = aggregate(rows, (10,))["objects"]
    assert sorted(objects) == ["a", "b"]
    assert objects["a"]["sim_success"]["10"] == pytest.approx(0.75)
    assert objects["b"]["views"] == 2 and objects["b"]["views_without_grasps"] == 1
    assert objects["b"]["sim_success"]["10"] == 0.0
    assert objects["b"]["counted_as_zero"]["coverage"]["10"] == 0.0


def test_per_object_fields_for_the_claims() -> None:
    """Each object's category, source mesh and per-view values counted as zero: their mean
    is the object's counted-as-zero figure; an unannotated view has no coverage (None)."""
    rows = [_row(4, 1.0, "a-p0"), _row(0, float("nan"), "a-p0"), _row(2, 0.5, "a-p1")]
    for i, r in enumerate(rows):
        r.update(category="blob", mesh="pybullet_data/a.obj", view=i % 2)
    rows[2]["coverage"] = {"10": float("nan")}
    rows[2]["annotated"] = False
    objects = aggregate(rows, (10,))["objects"]
    a0, a1 = objects["a-p0"], objects["a-p1"]
    assert a0["category"] == "blob" and a0["mesh"] == a1["mesh"] == "pybullet_data/a.obj"
    assert a0["view_ids"] == [0, 1] and a0["per_view"]["sim_success"]["10"] == [1.0, 0.0]
    assert (
        np.mean(a0["per_view"]["sim_success"]["10"]) == a0["counted_as_zero"]["sim_success"]["10"]
    )
    assert a1["per_view"]["coverage"]["10"] == [None]
    assert aggregate([_row(1, 0.5, "x")], (10,))["objects"]["x"]["mesh"] == "x"


class FixedNet(torch.nn.Module):
    """Returns fixed grasps (normalised frame) whatever the cloud."""

    def __init__(self, c1, c2, cos, scores):
        super().__init__()
        self.out = {
            "c1": torch.tensor(c1, dtype=torch.float32),
            "c2": torch.tensor(c2, dtype=torch.float32),
            "cos": torch.tensor(cos, dtype=torch.float32),
            "scores": torch.tensor(scores, dtype=torch.float32),
        }

    def predict(self, cloud):
        return [self.out]


def test_predictor_filters_and_sorts():
    s = np.array([0.11, 0.11, 0.22])
    c1 = np.array([[0.02, 0, 0.05], [0.05, 0, 0.05], [0.02, 0, 0.05], [0.01, 0, 0.001]]) / s
    c2 = np.array([[-0.02, 0, 0.05], [-0.05, 0, 0.05], [-0.02, 0, 0.05], [-0.01, 0, -0.005]]) / s
    scores = [0.6, 0.9, 0.4, 0.95]  # 2nd too wide (100 mm), 3rd below 0.5, 4th below the table
    net = FixedNet(c1, c2, [0.0, 0.0, 0.0, 0.0], scores)
    predictor = Predictor(net, ModelConfig(points=64), score_min=0.5)
    cloud = np.random.default_rng(0).uniform([-0.05, -0.05, 0.01], [0.05, 0.05, 0.1], (500, 3))
    pred = predictor(cloud, np.random.default_rng(0))
    assert pred.scores.tolist() == pytest.approx([0.6])
    assert pred.widths == pytest.approx([0.04])
    centres, quats, _ = contacts_to_pose(pred.contacts, pred.cos)
    assert np.allclose(centres, pred.centres) and np.allclose(quats, pred.quaternions_wxyz)
    assert pred.cloud.shape == (64, 3) and pred.seconds > 0
    frame = quat_wxyz_to_matrix(pred.quaternions_wxyz[0])
    assert frame[2, 2] >= 0  # approach from above the table
    two = FixedNet(c1[:1].repeat(2, 0), c2[:1].repeat(2, 0), [0.0, 0.5], [0.7, 0.8])
    pred = Predictor(two, ModelConfig(points=64))(cloud, np.random.default_rng(0))
    assert pred.scores.tolist() == pytest.approx([0.8, 0.7])


def test_predictor_rejects_an_empty_workspace():
    net = FixedNet(np.zeros((1, 3)), np.zeros((1, 3)), [0.0], [1.0])
    far = np.full((100, 3), 0.5)
    with pytest.raises(ValueError, match="no point left"):
        Predictor(net, ModelConfig(points=64))(far, np.random.default_rng(0))


def test_predictor_keeps_gpnet_grasps_in_metres():
    from l2g.models.gpnet import GPNet
    from l2g.models.gpnet_proposals import GPNetConfig
    from l2g.models.pointnet2 import PointNet2Config

    torch.manual_seed(0)
    enc = PointNet2Config().scaled(npoint_factor=0.125, width_factor=0.25)
    net = GPNet(GPNetConfig(encoder=enc, region_width=8, score_min=0.0))
    rng = np.random.default_rng(1)
    cloud = rng.uniform([-0.04, -0.03, 0.0], [0.04, 0.03, 0.12], (2000, 3))  # a box, metres
    predictor = Predictor(net, ModelConfig(points=512), score_min=0.0, proposal_cap=500)
    pred = predictor(cloud, np.random.default_rng(0))
    assert len(pred.scores) > 0 and pred.proposals > 500 and pred.capped == pred.proposals - 500
    # each first contact is a point of the cloud the model saw, in the table frame (metres)
    gap = np.linalg.norm(pred.contacts[:, 0, None] - pred.cloud[None], axis=-1).min(1)
    assert gap.max() < 1e-6
    assert (pred.centres[:, 2] > 0).all() and (pred.widths < 0.085).all()


def test_threshold_grid_runs_from_the_ceiling_down_to_zero():
    assert threshold_grid(0.5, 0.05) == [0.5, 0.45, 0.4, 0.35, 0.3, 0.25, 0.2, 0.15, 0.1, 0.05, 0.0]
    assert threshold_grid(0.0, 0.05) == [0.0]
    assert threshold_grid(0.12, 0.05) == [0.12, 0.07, 0.02, 0.0]


def test_choose_threshold_takes_the_largest_that_leaves_few_views_empty():
    cfg = EvaluateConfig(score_min=0.5, calibrate_max_empty=0.1)
    # 20 views: 17 with a grasp scored >= 0.5, one best at 0.33, one at 0.12, one with none
    best = np.array([0.9] * 17 + [0.33, 0.12, -np.inf])
    out = choose_threshold(best, cfg)
    assert out["threshold"] == 0.3  # 0.5 .. 0.35 leave 3 of 20 (15%) empty, 0.3 leaves 2
    assert out["empty_share"]["0.50"] == pytest.approx(0.15)
    assert out["empty_share"]["0.30"] == pytest.approx(0.10)
    assert out["views"] == 20
    # a model that keeps grasps everywhere keeps the authors' threshold
    assert choose_threshold(np.full(8, 0.7), cfg)["threshold"] == 0.5
    # none reaches the share: the lowest, 0 (every grasp the filters keep)
    assert choose_threshold(np.full(8, -np.inf), cfg)["threshold"] == 0.0
    assert EvaluateConfig(score_min=0.4).score_min == 0.4
    with pytest.raises(ConfigError):
        EvaluateConfig(calibrate_max_empty=1.0)
    with pytest.raises(ConfigError):
        EvaluateConfig(score_min=1.5)
