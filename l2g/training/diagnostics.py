"""The pose heads' precision on the validation views as a run trains: at each checkpoint
(`l2g.training.train`, logged to MLflow with the validation losses and kept in the training
report's "val" and "diagnostics"), on the first view of every validation object:

- offset_mm_median, offset_mm_p90: the distance in millimetres between a decoded grasp's
  centre and its target's. GPNet: the pose head's centre (cell centre - offset * radius) on
  the proposals at a successful annotated pair, against that pair's centre. L2G: each
  predicted grasp's centre against the positive annotation it is matched to in training
  (`l2g.training.losses.match_positives`: the nearest first contact, then the nearest in
  rotation).
- angle_deg_median, angle_deg_p90: the rotation between the decoded grasp and that target
  (2 arccos |<q, q'>|, either finger order), degrees. GPNet's target: its contact mirrored
  through the pair's centre with the nearest of the pair's successful pitches (what the pose
  head would decode without error).
- collision_share, decoded_success: of SIMULATED of those decoded grasps a view (a fixed
  random draw), the shares whose simulated trial collides with the object
  at the start and that succeed (`l2g.data.sim`).
- antipodal_precision, antipodal_recall (GPNet): of PROPOSALS proposals of each view drawn
  uniformly (the test-time mixture), those the antipodal head accepts (>= 0.5) that are
  positive, and the positives it accepts.

Fixed draws (seeded by the view), so the figures of two checkpoints are on the same grasps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from l2g.config import Config
from l2g.data.dataset import DataSet
from l2g.data.sim import COLLISION_OBJECT, SUCCESS
from l2g.models.geometry import (
    contacts_to_pose_torch,
    denormalise_points,
    ordered_to_canonical_cos_torch,
    symmetric_quat_dots,
)
from l2g.models.gpnet import GPNet
from l2g.models.gpnet_proposals import grasp_from_proposal
from l2g.models.l2g_net import L2GNet
from l2g.training.examples import _SCALE, ViewExample
from l2g.training.losses import match_positives

DIAGNOSTICS = tuple(
    f"val_{k}"
    for k in (
        "offset_mm_median",
        "offset_mm_p90",
        "angle_deg_median",
        "angle_deg_p90",
        "collision_share",
        "decoded_success",
        "antipodal_precision",
        "antipodal_recall",
    )
)
PROPOSALS = 4000  # GPNet proposals a view for the antipodal precision and recall
POSES = 512  # GPNet's proposals at successful pairs a view for the pose errors
SIMULATED = 16  # decoded grasps a view simulated


def _angle_deg(q: Tensor, q_target: Tensor, mask: Tensor | None = None) -> Tensor:
    """(G, 4), (G, A, 4), mask (G, A) bool (None: all) -> (G,) the smallest rotation angle to
    any of the real targets, degrees (either finger order)."""
    dots = symmetric_quat_dots(q[:, None], q_target)[:, 0]  # (G, A)
    if mask is not None:
        dots = dots.masked_fill(~mask, 0.0)
    return torch.rad2deg(2.0 * torch.acos(dots.amax(-1).clamp(max=1.0)))


def _pose(c1: Tensor, c2: Tensor, cos: Tensor) -> tuple[Tensor, Tensor]:
    centre, quat, _ = contacts_to_pose_torch(c1, c2, ordered_to_canonical_cos_torch(c1, c2, cos))
    return centre, quat


def _gpnet_view(net: GPNet, ex: ViewExample, device: torch.device) -> dict:
    """GPNet's errors, antipodal counts and decoded grasps on one view."""
    view, gen = ex.gpnet, torch.Generator().manual_seed(ex.view)
    cloud = torch.from_numpy(ex.cloud * _SCALE).to(device)
    encoded = ex.encoded[0].to(device) if ex.encoded is not None else None
    n = len(view.candidates)
    draw = torch.randperm(n, generator=gen)[:PROPOSALS]
    good = view.success.nonzero()[:, 0]
    good = good[torch.randperm(len(good), generator=gen)[:POSES]]
    pick = torch.cat([draw, good])
    proposals = view.candidates.subset(pick.to(view.candidates.contact.device))
    proposals = type(proposals)(*(t.to(device) for t in vars(proposals).values()))
    antipodal, offset, cos = net.proposal_outputs(cloud, proposals, encoded)
    accept, positive = antipodal[: len(draw)] >= 0.5, view.positive[draw].to(device)
    target = view.targets(good)
    c1 = cloud[proposals.contact[len(draw) :]]
    cell = proposals.centre[len(draw) :]
    centre, c2 = grasp_from_proposal(c1, cell, offset[len(draw) :])
    t_centre, t_c2 = grasp_from_proposal(c1, cell, target.offset.to(device))
    _, quat = _pose(c1, c2, cos[len(draw) :])
    a, t_cos = target.cos.shape[1], target.cos.to(device)
    _, t_quat = _pose(c1[:, None].expand(-1, a, -1), t_c2[:, None].expand(-1, a, -1), t_cos)
    return {
        "offset_mm": 1000.0 * torch.linalg.vector_norm(centre - t_centre, dim=-1),
        "angle_deg": _angle_deg(quat, t_quat, target.cos_mask.to(device)),
        "counts": (
            int((accept & positive).sum()),
            int((accept & ~positive).sum()),
            int((~accept & positive).sum()),
        ),
        "decoded": _pose(c1, c2, cos[len(draw) :]),
    }


def _l2g_view(net: L2GNet, ex: ViewExample, device: torch.device) -> dict:
    """L2G's errors and decoded grasps (every predicted grasp) on one view."""
    cloud = torch.from_numpy(ex.cloud)[None].to(device)
    indices = ex.indices if ex.encoded is None else None
    out = net.predict(cloud, indices)[0]
    c1, c2 = denormalise_points(out["c1"]), denormalise_points(out["c2"])
    pos = [denormalise_points(torch.from_numpy(a).to(device)) for a in (ex.pos_c1, ex.pos_c2)]
    cos = torch.from_numpy(ex.pos_cos).to(device)
    centre, quat, t_centre, t_quat = match_positives(
        c1[None], c2[None], out["cos"][None], pos[0][None], pos[1][None], cos[None]
    )
    return {
        "offset_mm": 1000.0 * torch.linalg.vector_norm(centre[0] - t_centre[0], dim=-1),
        "angle_deg": _angle_deg(quat[0], t_quat[0][:, None]),
        "decoded": (centre[0], quat[0]),
    }


def _simulate(root: Path, decoded: dict[str, list[tuple[Tensor, Tensor]]]) -> np.ndarray:
    """The simulated outcomes of each object's decoded grasps, SIMULATED a view (an object
    without a URDF, as in hand-made test sets, is not simulated)."""
    from l2g.data.sim.trial import GraspSimulator

    ds, outcomes = DataSet(root), []
    for obj_id, views in decoded.items():
        centres, quats = [], []
        for view, (centre, quat) in enumerate(views):
            gen = torch.Generator().manual_seed(view)
            pick = torch.randperm(len(centre), generator=gen)[:SIMULATED].to(centre.device)
            centres.append(centre[pick].double().cpu().numpy())
            quats.append(quat[pick].double().cpu().numpy())
        if sum(len(c) for c in centres) and ds.urdf(obj_id).is_file():
            with GraspSimulator(ds.urdf(obj_id), mode="fast") as sim:
                outcomes.append(sim.run(np.concatenate(centres), np.concatenate(quats)))
    return np.concatenate(outcomes) if outcomes else np.zeros(0, dtype=int)


def _quantiles(values: list[Tensor], name: str) -> dict[str, float]:
    v = torch.cat(values).double().cpu().numpy() if values else np.zeros(0)
    if not len(v):
        return {}
    return {f"{name}_median": float(np.median(v)), f"{name}_p90": float(np.quantile(v, 0.9))}


@torch.no_grad()
def pose_diagnostics(
    net: torch.nn.Module,
    objects: Sequence[Sequence[ViewExample]],
    root: Path | None,
    device: torch.device,
) -> dict[str, float]:
    """The module docstring's figures, named val_<figure>, on the first view of each object
    (the validation objects of the run); root: their data set (for the simulation; None:
    no collision_share, decoded_success). L2G's variants without a learned sampler as L2G."""
    views = [v[0] for v in objects if v]
    if not views or not isinstance(net, (GPNet, L2GNet)):
        return {}
    was_training = net.training
    net.eval()
    rows = [(_gpnet_view if isinstance(net, GPNet) else _l2g_view)(net, ex, device) for ex in views]
    net.train(was_training)
    out = {
        **_quantiles([r["offset_mm"] for r in rows], "offset_mm"),
        **_quantiles([r["angle_deg"] for r in rows], "angle_deg"),
    }
    if isinstance(net, GPNet):
        tp, fp, fn = (sum(r["counts"][i] for r in rows) for i in range(3))
        out["antipodal_precision"] = tp / (tp + fp) if tp + fp else math.nan
        out["antipodal_recall"] = tp / (tp + fn) if tp + fn else math.nan
    if root is not None:
        decoded: dict[str, list] = {}
        for ex, r in zip(views, rows, strict=True):
            decoded.setdefault(ex.obj_id, []).append(r["decoded"])
        outcome = _simulate(root, decoded)
        if len(outcome):
            out["collision_share"] = float((outcome == COLLISION_OBJECT).mean())
            out["decoded_success"] = float((outcome == SUCCESS).mean())
    return {f"val_{k}": v for k, v in out.items() if np.isfinite(v)}


def training_report(
    name: str,
    seed: int,
    cfg: Config,
    history: list[dict[str, float]],
    seconds: float,
    train_objs: Sequence[Sequence[ViewExample]],
    dropped: int,
    val_dropped: int,
) -> dict[str, Any]:
    """The training metrics file: final losses, validation, the pose diagnostics over
    training (`pose_diagnostics`, at each checkpoint), sigma over training, timing."""
    last = history[-1] if history else {}
    floor = cfg.model.l2g.sigma_floor
    at_floor = next(
        (r["step"] for r in history if r.get("sigma", floor + 1) <= floor * (1 + 1e-6)), None
    )
    val = [r for r in history if "val_loss" in r]
    return {
        "model": name,
        "seed": seed,
        "profile": cfg.profile,
        "steps": cfg.train.steps,
        "batch_size": cfg.train.batch_size,
        "points": cfg.model.points,
        "train_objects": len(train_objs),
        "train_views": sum(len(v) for v in train_objs),
        "views_left_out": {"train": dropped, "val": val_dropped},
        "seconds": round(seconds, 1),
        "seconds_per_step": round(seconds / max(1, cfg.train.steps), 4),
        "final": {k: v for k, v in last.items() if k != "step" and not k.startswith("val_")},
        "val": {k: v for k, v in (val[-1] if val else {}).items() if k.startswith("val_")},
        "val_loss": [[r["step"], r["val_loss"]] for r in val],
        "diagnostics": [
            [r["step"], {k[4:]: r[k] for k in DIAGNOSTICS if k in r}]
            for r in history
            if any(k in r for k in DIAGNOSTICS)
        ],
        "sigma": [[r["step"], r["sigma"]] for r in history if "sigma" in r],
        "sigma_floor_step": at_floor,
    }
