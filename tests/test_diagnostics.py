"""The pose diagnostics of a training run (l2g/training/diagnostics.py) on hand-made views where
the right figures are known."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import torch

import l2g.training.diagnostics as DG
from l2g.models import gpnet_proposals as GP
from l2g.models import gpnet_targets as GT
from l2g.models.l2g_net import L2GConfig, L2GNet
from l2g.models.pointnet2 import PointNet2Config
from l2g.training.examples import _SCALE, ViewExample

sys.path.insert(0, str(Path(__file__).parent))
from test_gpnet import BOX, annotations, confident_net, tiny_cfg, two_faces  # noqa: E402


def test_angle_is_the_smallest_rotation_to_a_real_target() -> None:
    identity = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    half = math.radians(15.0)
    about_z = torch.tensor([[math.cos(half), 0.0, 0.0, math.sin(half)]], dtype=torch.float64)
    targets = torch.stack([about_z, identity], 1)  # (1, 2, 4): 30 degrees, 0 degrees
    assert DG._angle_deg(identity, targets).item() < 1e-5
    only_first = torch.tensor([[True, False]])
    assert abs(DG._angle_deg(identity, targets, only_first).item() - 30.0) < 1e-5


def gpnet_example(cfg: GP.GPNetConfig) -> ViewExample:
    cloud = two_faces()
    ann = annotations(cloud)
    scale = torch.as_tensor(_SCALE)
    view = GT.view_candidates(
        cloud, *BOX, **ann, cfg=cfg, rng=np.random.default_rng(0)
    )  # fmt: skip
    empty = np.zeros((0, 3), np.float32)
    ex = ViewExample("faces", 0, (cloud / scale).numpy(), empty, empty, empty,
                     np.zeros(0, np.float32), empty, empty, np.zeros(0, np.float32),
                     np.zeros(0, bool), np.zeros(0, np.int64))  # fmt: skip
    ex.gpnet = view
    return ex


def test_gpnet_figures_of_a_net_that_accepts_all_and_regresses_zero() -> None:
    cfg = tiny_cfg()
    ex = gpnet_example(cfg)
    view = ex.gpnet
    assert len(view.candidates) <= DG.PROPOSALS and int(view.success.sum()) <= DG.POSES
    net = confident_net(cfg)  # antipodal 1, offset 0, cos 0 everywhere
    out = DG.pose_diagnostics(net, [[ex]], None, torch.device("cpu"))
    # every proposal accepted: precision the positive share, recall 1
    assert abs(out["val_antipodal_precision"] - view.positive.double().mean().item()) < 1e-9
    assert out["val_antipodal_recall"] == 1.0
    # offset 0: each decoded centre is its cell centre, the error |offset target| * radius
    good = view.success.nonzero()[:, 0]
    err = 1000.0 * GP.CELL_RADIUS * torch.linalg.vector_norm(view.targets(good).offset, dim=-1)
    assert abs(out["val_offset_mm_median"] - float(np.median(err.numpy()))) < 1e-3
    assert abs(out["val_offset_mm_p90"] - float(np.quantile(err.numpy(), 0.9))) < 1e-3
    assert 0.0 <= out["val_angle_deg_median"] <= out["val_angle_deg_p90"] <= 180.0
    assert "val_collision_share" not in out  # no data set: nothing simulated


def test_l2g_figures_of_predictions_shifted_by_a_known_distance() -> None:
    net = L2GNet(L2GConfig(encoder=PointNet2Config().scaled(0.125, 0.25), m=8, nn=4))
    scale = torch.as_tensor(_SCALE, dtype=torch.float32)
    c1 = torch.tensor([[0.03, 0.0, 0.05], [0.03, 0.01, 0.07]])
    c2 = torch.tensor([[-0.03, 0.0, 0.05], [-0.03, 0.01, 0.07]])
    cos = torch.tensor([0.0, 0.5])
    # the predictions: the positives with the second contact 4 mm further along -x (the
    # centre 2 mm off, the closing axis unturned) and the same pitches
    shift = torch.tensor([-0.004, 0.0, 0.0])

    def predict(cloud: torch.Tensor, indices: object = None) -> list[dict[str, torch.Tensor]]:
        return [{"c1": c1 / scale, "c2": (c2 + shift) / scale, "cos": cos, "scores": cos}]

    net.predict = predict  # type: ignore[method-assign]
    empty = np.zeros((0, 3), np.float32)
    ex = ViewExample("pair", 0, np.zeros((64, 3), np.float32), empty,
                     (c1 / scale).numpy(), (c2 / scale).numpy(), cos.numpy(), empty, empty,
                     np.zeros(0, np.float32), np.zeros(0, bool), np.zeros(0, np.int64))  # fmt: skip
    out = DG.pose_diagnostics(net, [[ex]], None, torch.device("cpu"))
    assert abs(out["val_offset_mm_median"] - 2.0) < 1e-3
    assert abs(out["val_offset_mm_p90"] - 2.0) < 1e-3
    assert out["val_angle_deg_median"] < 0.1
    assert "val_antipodal_precision" not in out
