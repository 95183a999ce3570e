"""Predictions on the test views and their metrics (REFERENCE.md, "Rule-based metrics").

Per test view: the model predicts from the raw view (`Predictor`: cleaning, resampling,
normalising, the network with its sampling and grouping, the filters score >= 0.5, width <
85 mm, centre above the table, sorting by score; timed as a whole, nothing cached), then

- rule-based success@k: the share of the top-k% predictions that lie within 25 mm (centre
  distance) and 30 degrees (rotation angle) of one and the same positive annotated grasp of
  the object, both tests strict; with the finger orders taken as one grasp (default) and in
  the authors' strict variant;
- coverage@k: the share of the object's positive annotated grasps matched by a top-k%
  prediction under the same tests;
- simulation-based success@k: the share of the top-k% predictions that succeed in the data
  stage's simulator (every prediction simulated, or a rank-stratified subsample of
  `sim_per_view` per view, then reported as an estimate);
- the random-candidate baseline: the success rate of the annotated candidates whose two
  contacts are visible in the view (a point of the cleaned view within 3.5 mm of each).

Top-k% of n ranked predictions is max(1, int(k n)) for every metric. Each test view holds one
object, so the authors' "mean over shapes within a view, then over views" is the mean over
views; views without predictions are left out (the authors' way) and, separately, counted as
zero, with their number.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from l2g.config import EvaluateConfig, ModelConfig
from l2g.data.dataset import (
    DataSet,
    clean_cloud,
    model_cloud,
    model_input,
    read_npz,
    test_objects,
    view_points,
    view_rng,
)
from l2g.data.render import visible_contacts
from l2g.data.sim import SUCCESS
from l2g.device import denormals_kept
from l2g.grasp import (
    centre_distance,
    contacts_to_pose,
    ordered_to_canonical_cos,
    rotation_angle,
    top_count,
)
from l2g.models.geometry import NORMALISE
from l2g.models.gpnet import GPNet

_SCALE = np.asarray(NORMALISE, dtype=np.float64)
METRICS = ("sim_success", "rule_success", "rule_success_strict", "coverage", "coverage_strict")


@dataclass
class Prediction:
    """Grasps of one cloud sorted by score, descending: centres (G, 3), quaternions_wxyz
    (G, 4), widths (G,), scores (G,), contacts (G, 2, 3), cos (G,); metres, table frame.
    cloud: the (N, 3) points the model saw; seconds: raw cloud to grasps."""

    centres: np.ndarray
    quaternions_wxyz: np.ndarray
    widths: np.ndarray
    scores: np.ndarray
    contacts: np.ndarray
    cos: np.ndarray
    cloud: np.ndarray
    seconds: float
    proposals: int = 0  # GPNet: the proposals its algorithm formed on the cloud
    capped: int = 0  # GPNet: how many of them a proposal cap left unscored

    def arrays(self) -> dict[str, np.ndarray]:
        """The prediction file's arrays (DESIGN.md, "Contracts")."""
        return {
            "centres": self.centres,
            "quaternions_wxyz": self.quaternions_wxyz,
            "widths": self.widths,
            "scores": self.scores,
            "contacts": self.contacts,
            "cos": self.cos,
        }


class Predictor:
    """A trained network (L2G or GPNet) as a grasp planner: raw cloud (P, 3) in the table
    frame, metres, -> `Prediction`. The filters are REFERENCE.md's (score, width, height of
    the centre); GPNet's own inference applies them too, with its NMS, on every proposal
    unless its config caps them (the count is in `Prediction.proposals` / `capped`)."""

    def __init__(
        self,
        net: torch.nn.Module,
        model: ModelConfig,
        score_min: float = 0.5,
        max_width: float = 0.085,
        device: torch.device | str = "cpu",
        proposal_cap: int | None = None,
    ) -> None:
        """proposal_cap: GPNet scores at most this many proposals (0: every one; None: its
        config's, every one unless set)."""
        self.net = net.eval().to(device)
        self.proposal_cap = proposal_cap
        self.points = model.points
        self.score_min, self.max_width = score_min, max_width
        self.device = torch.device(device)

    @classmethod
    def of(
        cls,
        net: torch.nn.Module,
        model: ModelConfig,
        cfg: EvaluateConfig,
        device: torch.device | str,
        proposal_cap: int | None = None,
    ) -> Predictor:
        """With the filters of an evaluate section (its proposal_cap unless one is given)."""
        cap = cfg.proposal_cap if proposal_cap is None else proposal_cap
        return cls(net, model, cfg.score_min, cfg.max_width, device, proposal_cap=cap)

    @torch.no_grad()
    def __call__(
        self, points: np.ndarray, rng: np.random.Generator, shelf: bool = True, crop: bool = True
    ) -> Prediction:
        """shelf, crop: the set's cleaning rule (l2g.data.dataset.model_input)."""
        start = time.perf_counter()
        cloud = model_cloud(points, self.points, rng, shelf, crop)
        proposals = capped = 0
        if isinstance(self.net, GPNet):
            generator = torch.Generator().manual_seed(int(rng.integers(0, 2**62)))
            x = torch.from_numpy(cloud.astype(np.float32)).to(self.device)
            out = self.net.predict(x, generator, cap=self.proposal_cap)
            proposals, capped = int(out["n_proposals"]), int(out["n_capped"])
            scale = np.ones(3)  # GPNet works in metres
        else:
            x = torch.from_numpy((cloud / _SCALE).astype(np.float32))[None].to(self.device)
            out = self.net.predict(x)[0]
            scale = _SCALE  # L2G in the normalised frame
        c1 = out["c1"].double().cpu().numpy() * scale
        c2 = out["c2"].double().cpu().numpy() * scale
        scores = out["scores"].double().cpu().numpy()
        contacts = np.stack([c1, c2], axis=1)
        cos = ordered_to_canonical_cos(contacts, out["cos"].double().cpu().numpy())
        centres, quats, widths = contacts_to_pose(contacts, cos)
        keep = (scores >= self.score_min) & (widths < self.max_width) & (centres[:, 2] > 0)
        order = np.flatnonzero(keep)[np.argsort(-scores[keep], kind="stable")]
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        seconds = time.perf_counter() - start
        return Prediction(
            centres=centres[order],
            quaternions_wxyz=quats[order],
            widths=widths[order],
            scores=scores[order],
            contacts=contacts[order],
            cos=cos[order],
            cloud=cloud,
            seconds=seconds,
            proposals=proposals,
            capped=capped,
        )


# -------------------------------------------------------------------------- metrics


def load_predictor(
    checkpoint: Path,
    model: str | None,
    cfg: EvaluateConfig,
    device: torch.device | str,
    proposal_cap: int | None = None,
) -> tuple[Predictor, dict[str, Any]]:
    """A checkpoint's network as the evaluate stage predicts with it (`Predictor.of` the
    evaluate section `cfg`), and the checkpoint's payload; model: the name it must hold
    (None: any). Raises CheckpointError (a ValueError) naming the file."""
    from l2g.training.checkpoints import model_from_checkpoint

    net, model_cfg, payload = model_from_checkpoint(checkpoint, model, device)
    return Predictor.of(net, model_cfg, cfg, device, proposal_cap), payload


def match_matrix(
    centres: np.ndarray,
    quats: np.ndarray,
    pos_centres: np.ndarray,
    pos_quats: np.ndarray,
    max_distance: float,
    max_angle_rad: float,
    symmetric: bool,
) -> np.ndarray:
    """(G, P) bool: prediction g lies within max_distance (m) and max_angle_rad of positive p,
    both strict. Predictions centres (G, 3), quats (G, 4); positives (P, 3), (P, 4)."""
    if len(centres) == 0 or len(pos_centres) == 0:
        return np.zeros((len(centres), len(pos_centres)), dtype=bool)
    near = centre_distance(centres[:, None], pos_centres[None]) < max_distance
    angle = np.full(near.shape, np.inf)
    g, p = np.nonzero(near)
    angle[g, p] = rotation_angle(quats[g], pos_quats[p], symmetric=symmetric)
    return near & (angle < max_angle_rad)


def rule_metrics(match: np.ndarray, ks: Sequence[int]) -> tuple[dict[str, float], dict[str, float]]:
    """From match (G, P) of score-sorted predictions: success@k (share of the top-k% matching
    some positive) and coverage@k (share of positives matched by a top-k% prediction), per k.
    NaN where there is no prediction (success) or no positive (coverage)."""
    g, p = match.shape
    success, coverage = {}, {}
    for k in ks:
        top = match[: top_count(g, k)]
        success[str(k)] = float(top.any(axis=1).mean()) if g else float("nan")
        coverage[str(k)] = float(top.any(axis=0).mean()) if p and g else (0.0 if p else np.nan)
    return success, coverage


def sim_subsample(n: int, cap: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of the ranked predictions to simulate: all of them when cap is 0 or n <= cap,
    else one drawn at random from each of `cap` equal rank strata (an unbiased estimate of
    success@k for every k, the top ranks included)."""
    if cap == 0 or n <= cap:
        return np.arange(n)
    return np.array([rng.choice(s) for s in np.array_split(np.arange(n), cap)])


def sim_metrics(outcome: np.ndarray, ks: Sequence[int]) -> dict[str, float]:
    """success@k from outcome (G,) of score-sorted predictions; -1 marks one not simulated
    (left out of the share). NaN without predictions."""
    out = {}
    for k in ks:
        top = outcome[: top_count(len(outcome), k)]
        top = top[top >= 0]
        out[str(k)] = float((top == SUCCESS).mean()) if len(top) else float("nan")
    return out


def random_candidate_rate(
    cleaned_view: np.ndarray, grasps: Mapping[str, np.ndarray], radius: float
) -> float:
    """Success rate of the annotated candidates with both contacts visible in the view; NaN
    when none is."""
    with denormals_kept():  # cKDTree's build can crash with flushing on (l2g.device)
        visible = visible_contacts(cleaned_view, grasps["contacts"], radius).all(axis=1)
    return float(grasps["success"][visible].mean()) if visible.any() else float("nan")


def _view_means(rows: Sequence[Mapping[str, Any]], ks: Sequence[int]) -> dict[str, Any]:
    with_grasps = [r for r in rows if r["grasps"] > 0]
    out: dict[str, Any] = {"views": len(rows), "views_without_grasps": len(rows) - len(with_grasps)}
    zero: dict[str, Any] = {}
    annotated = [r for r in rows if r.get("annotated", True)]  # rule metrics: these views
    for name in METRICS:
        out[name], zero[name] = {}, {}
        scored = rows if name == "sim_success" else annotated
        for k in ks:
            vals = np.array([r[name][str(k)] for r in with_grasps], dtype=float)
            vals = vals[np.isfinite(vals)]
            out[name][str(k)] = float(vals.mean()) if len(vals) else None
            total = float(vals.sum()) if len(vals) else 0.0
            zero[name][str(k)] = total / len(scored) if scored else None
    out["counted_as_zero"] = zero
    rates = np.array([r["random_candidate"] for r in rows], dtype=float)
    rates = rates[np.isfinite(rates)]
    out["random_candidate"] = {
        "success": float(rates.mean()) if len(rates) else None,
        "views": int(len(rates)),
    }
    return out


VIEW_METRICS = ("sim_success", "coverage")  # per view in "objects": the claims' metrics


def _object_fields(rows: Sequence[Mapping[str, Any]], ks: Sequence[int]) -> dict[str, Any]:
    """What the claims' resampling and variance components read per test object: its
    category, the mesh it was made from (`mesh`: an external pose's source mesh, else the
    object itself), its views and, per view, VIEW_METRICS with a view without a grasp
    counted as zero (None where a view is not scored: no annotations for coverage)."""
    first = rows[0]
    per_view: dict[str, Any] = {}
    for name in VIEW_METRICS:
        per_view[name] = {}
        for k in ks:
            values = []
            for r in rows:
                value = r[name][str(k)] if r["grasps"] > 0 else 0.0
                scored = name == "sim_success" or r.get("annotated", True)
                values.append((float(value) if np.isfinite(value) else 0.0) if scored else None)
            per_view[name][str(k)] = values
    return {
        "category": first.get("category"),
        "mesh": first.get("mesh", first["object"]),
        "view_ids": [int(r.get("view", i)) for i, r in enumerate(rows)],
        "per_view": per_view,
    }


def aggregate(rows: Sequence[Mapping[str, Any]], ks: Sequence[int]) -> dict[str, Any]:
    """Means over views of the per-view metrics: left out where a view has no prediction
    (the authors' way) and with such views counted as zero; the same per test object under
    "objects" (for confidence intervals over objects), with `_object_fields`."""
    out = _view_means(rows, ks)
    by_object: dict[str, list[Mapping[str, Any]]] = {}
    for r in rows:
        by_object.setdefault(r["object"], []).append(r)
    out["objects"] = {
        obj: {**_view_means(views, ks), **_object_fields(views, ks)}
        for obj, views in sorted(by_object.items())
    }
    ms = np.array([r["inference_ms"] for r in rows], dtype=float)
    out["inference_ms"] = (
        {"min": float(ms.min()), "median": float(np.median(ms)), "max": float(ms.max())}
        if len(ms)
        else None
    )
    proposals = np.array([r.get("proposals", 0) for r in rows], dtype=float)
    if len(proposals) and proposals.any():  # GPNet: proposals formed and left unscored by a cap
        capped = np.array([r.get("proposals_capped", 0) for r in rows], dtype=float)
        out["proposals_per_view"] = {
            "mean": float(proposals.mean()),
            "max": float(proposals.max()),
            "capped_share": float(capped.sum() / proposals.sum()),
        }
    counts = np.array([r["grasps"] for r in rows])
    out["grasps_per_view"] = {
        "mean": float(counts.mean()) if len(counts) else 0.0,
        "median": float(np.median(counts)) if len(counts) else 0.0,
    }
    return out


# ------------------------------------------------------------------------- test sets


def predict_set(
    predictor: Predictor,
    ds: DataSet,
    objects: Sequence[dict],
    seed: int,
    warmup: int,
    views_per_object: int = 0,
) -> list[tuple[dict, int, Prediction, np.ndarray]]:
    """Predictions for every view of every object (the first views_per_object views of
    each when > 0): (object, view, prediction, cleaned view). `warmup` untimed predictions
    on the first view come first."""
    out = []
    for i, obj in enumerate(objects):
        views = read_npz(ds.views(obj["id"]), ("points", "offsets"))
        n_views = len(views["offsets"]) - 1
        for v in range(min(n_views, views_per_object) if views_per_object else n_views):
            raw, rule = view_points(views, v), model_input(obj)
            if i == 0 and v == 0:
                for _ in range(warmup):
                    predictor(raw, view_rng(seed, obj["id"], v), **rule)
            pred = predictor(raw, view_rng(seed, obj["id"], v), **rule)
            out.append((obj, v, pred, clean_cloud(raw.astype(np.float64), **rule)))
    return out


def threshold_grid(ceiling: float, step: float) -> list[float]:
    """ceiling, ceiling - step, ... down to 0 (rounded to 1e-6), descending."""
    n = int(np.floor(ceiling / step + 1e-9))
    grid = [round(ceiling - i * step, 6) for i in range(n + 1)]
    return grid if grid[-1] == 0.0 else [*grid, 0.0]


def calibrate(
    predictor: Predictor, data_root: Path, test_set: str, cfg: EvaluateConfig
) -> dict[str, Any]:
    """The score threshold for a model that keeps too few grasps at the authors' 0.5: the
    largest t of `threshold_grid(cfg.score_min, cfg.calibrate_step)` that leaves at most
    cfg.calibrate_max_empty of the validation views of `test_set` (the first
    cfg.views_per_object of each validation object) without a grasp, else the grid's last, 0.
    Chosen on the validation objects only; the predictor's own threshold is used for
    nothing (every grasp it keeps after its width and height filters counts). Returns the
    threshold, the empty share at each grid value and the views counted."""
    ds, objects = test_objects(data_root, test_set, "val")
    if not objects:
        raise ValueError(f"{ds.root}: no validation objects to calibrate the threshold on")
    saved, predictor.score_min = predictor.score_min, 0.0
    try:
        predictions = predict_set(predictor, ds, objects, cfg.seed, 0, cfg.views_per_object)
    finally:
        predictor.score_min = saved
    best = np.array([p.scores[0] if len(p.scores) else -np.inf for _, _, p, _ in predictions])
    return {"split": f"{test_set}-val", **choose_threshold(best, cfg)}


def choose_threshold(best: np.ndarray, cfg: EvaluateConfig) -> dict[str, Any]:
    """From each validation view's best score (-inf: no grasp at any score), the largest
    grid threshold leaving at most cfg.calibrate_max_empty of the views without a grasp
    (a view keeps a grasp at t when its best score is >= t), else 0."""
    grid = threshold_grid(cfg.score_min, cfg.calibrate_step)
    empty = {t: float((best < t).mean()) for t in grid}
    chosen = next((t for t in grid if empty[t] <= cfg.calibrate_max_empty + 1e-12), grid[-1])
    return {
        "threshold": chosen,
        "views": int(len(best)),
        "max_empty": cfg.calibrate_max_empty,
        "empty_share": {f"{t:.2f}": v for t, v in empty.items()},
    }


def _view_row(
    obj: dict,
    v: int,
    pred: Prediction,
    n: int,
    outcome: np.ndarray,
    grasps: Mapping[str, np.ndarray],
    rate: float,
    cfg: EvaluateConfig,
) -> dict[str, Any]:
    """One view's metrics from the first n of its score-sorted predictions (all of them, or
    the prefix that a higher threshold keeps) and their simulation outcomes."""
    pos = grasps["success"]
    max_angle = np.deg2rad(cfg.max_angle_deg)
    row: dict[str, Any] = {
        "object": obj["id"],
        "category": obj["category"],
        "mesh": obj["source"] if "resting_pose" in obj else obj["id"],  # a pose's own mesh
        "view": v,
        "grasps": int(n),
        "simulated": int((outcome[:n] >= 0).sum()),
        "inference_ms": 1000.0 * pred.seconds,
        "proposals": pred.proposals,
        "proposals_capped": pred.capped,
        "random_candidate": rate,
        "sim_success": sim_metrics(outcome[:n], cfg.ks),
    }
    for symmetric, suffix in ((True, ""), (False, "_strict")):
        match = match_matrix(
            pred.centres[:n],
            pred.quaternions_wxyz[:n],
            grasps["centres"][pos],
            grasps["quats_wxyz"][pos],
            cfg.max_distance,
            max_angle,
            symmetric,
        )
        success, coverage = rule_metrics(match, cfg.ks)
        if not obj.get("annotated", True):  # a released shape without annotations: not
            success = coverage = dict.fromkeys(success, float("nan"))  # measured, not 0
        row["rule_success" + suffix], row["coverage" + suffix] = success, coverage
    if not obj.get("annotated", True):
        row["annotated"] = False
    return row


def simulate_views(
    ds: DataSet,
    predictions: Sequence[tuple[dict, int, Prediction, np.ndarray]],
    cfg: EvaluateConfig,
    radius: float,
    workers: int = 1,
    progress: bool = False,
) -> list[tuple[np.ndarray, dict[str, np.ndarray], float]]:
    """Per view of `predictions` ((object, view, prediction, cleaned view)): the simulator's
    outcome of each ranked grasp (-1 where cfg.sim_per_view's rank-stratified subsample left
    it out), the object's annotations and the view's random-candidate rate."""
    from l2g.data.sim.parallel import simulate_objects
    from l2g.workers.pool import simulation_pool

    jobs, picks = [], []
    for obj, v, pred, _ in predictions:
        pick = sim_subsample(
            len(pred.scores), cfg.sim_per_view, view_rng(cfg.seed + 1, obj["id"], v)
        )
        picks.append(pick)
        jobs.append((ds.urdf(obj["id"]), pred.centres[pick], pred.quaternions_wxyz[pick]))
    with simulation_pool(workers) as pool:
        results = simulate_objects(
            jobs, workers=workers, mode=cfg.sim_mode, progress=progress, pool=pool
        )
    grasps_of: dict[str, dict[str, np.ndarray]] = {}
    out = []
    for (obj, _, pred, cleaned), pick, sim in zip(predictions, picks, results, strict=True):
        if obj["id"] not in grasps_of:
            grasps_of[obj["id"]] = read_npz(
                ds.grasps(obj["id"]), ("contacts", "centres", "quats_wxyz", "success")
            )
        outcome = np.full(len(pred.scores), -1, dtype=np.int8)
        outcome[pick] = sim
        grasps = grasps_of[obj["id"]]
        out.append((outcome, grasps, random_candidate_rate(cleaned, grasps, radius)))
    return out


def evaluate_set(
    predictor: Predictor,
    data_root: Path,
    test_set: str,
    cfg: EvaluateConfig,
    radius: float,
    workers: int = 1,
    progress: bool = False,
    split: str = "test",
    also_at: float | None = None,
) -> tuple[dict[str, Any], list[dict[str, Any]], list[dict[str, Any]]]:
    """Predict, simulate and score one test set (or its `split`). Returns (summary, per-view
    rows, per-view records with the arrays for prediction files and recordings).

    also_at: a second, higher score threshold (the authors' 0.5 when the predictor's was
    calibrated lower). Its predictions are the score-sorted prefix of the same ones, so the
    same simulation serves both; its summary is under "authors_threshold"."""
    ds, objects = test_objects(data_root, test_set, split)
    if not objects:
        raise ValueError(f"{ds.root}: no test objects")
    predictions = predict_set(predictor, ds, objects, cfg.seed, cfg.warmup, cfg.views_per_object)
    scored = simulate_views(ds, predictions, cfg, radius, workers, progress)
    rows, rows_at, records = [], [], []
    for (obj, v, pred, _), (outcome, grasps, rate) in zip(predictions, scored, strict=True):
        rows.append(_view_row(obj, v, pred, len(pred.scores), outcome, grasps, rate, cfg))
        if also_at is not None:
            n_at = int((pred.scores >= also_at).sum())  # sorted: the first n_at
            rows_at.append(_view_row(obj, v, pred, n_at, outcome, grasps, rate, cfg))
        records.append(
            {
                "name": f"{obj['id']}/view_{v}",
                "object": obj["id"],
                "view": v,
                "points": pred.cloud,
                **pred.arrays(),
                "sim_outcome": outcome,
            }
        )
    summary = aggregate(rows, cfg.ks)
    summary["score_min"] = float(predictor.score_min)
    if also_at is not None:
        summary["authors_threshold"] = {"score_min": float(also_at), **aggregate(rows_at, cfg.ks)}
    summary["test_set"] = f"synthetic-{split}" if test_set == "synthetic" else test_set
    summary["views_per_object"] = cfg.views_per_object
    summary["proposal_cap"] = cfg.proposal_cap
    summary["simulated"] = int(sum(r["simulated"] for r in rows))
    summary["sim_estimated"] = bool(
        sum(r["simulated"] for r in rows) < sum(r["grasps"] for r in rows)
    )
    return summary, rows, records
