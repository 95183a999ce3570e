"""Any method's grasps scored on a set's test views with the evaluate stage's metrics.

A method writes one file per view, `<object>_v<view>.npz`, in one folder: `centres` (G, 3)
and `quaternions_wxyz` (G, 4), metres and the table frame of REFERENCE.md ("Grasp frame"),
and `scores` (G,) in any range, higher better. The authors' evaluator's output is read as
well: `view<v>/<shape>.npz` with `centers`, `quaternions` (wxyz) and `scores` (test_l2g.py
of antoalli/L2G; its centres are in the frame of the annotations its loader corrected, the
suite's frame). The evaluate stage's own prediction files
(data/eval/<run>/<set>/predictions/) have this shape, so `score` on them gives back that
stage's metrics. Each view's grasps are ranked by score, simulated in the data stage's
simulator and matched to the object's positive annotations exactly as `l2g.evaluation.evaluate`
does (rule-based success and coverage, simulation success, the random-candidate baseline,
views without a grasp left out and counted as zero). A view with no file counts as a view
without a grasp, and the summary says how many there were; a file that names no test view,
or holds malformed arrays, is an error naming the file. Nothing is filtered by score or
width: what a method proposes is what it is scored on.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from l2g.config import EvaluateConfig
from l2g.data.dataset import DataSet, clean_cloud, model_input, read_npz, view_points
from l2g.evaluation.evaluate import Prediction, _view_row, aggregate, simulate_views

FILE = re.compile(r"(?P<object>.+)_v(?P<view>\d+)\.npz")
AUTHORS_VIEW = re.compile(r"view\d+")  # test_l2g.py writes <out>/view<v>/<shape>.npz


class ScoreError(ValueError):
    """A prediction folder or file that cannot be scored; the message names it."""


def read_prediction(path: Path) -> Prediction:
    """One view's grasps from `path`, sorted by score (descending, stable)."""
    try:
        arrays = read_npz(path)
    except Exception as err:  # not an npz, unreadable
        raise ScoreError(f"{path}: not a prediction file ({err})") from None
    for ours, theirs in (("centres", "centers"), ("quaternions_wxyz", "quaternions")):
        if ours not in arrays and theirs in arrays:  # the authors' test_l2g.py names
            arrays[ours] = arrays[theirs]
    missing = [k for k in ("centres", "quaternions_wxyz", "scores") if k not in arrays]
    if missing:
        raise ScoreError(f"{path}: not a prediction file (no {', '.join(missing)})")
    centres = np.asarray(arrays["centres"], dtype=np.float64)
    quats = np.asarray(arrays["quaternions_wxyz"], dtype=np.float64)
    scores = np.asarray(arrays["scores"], dtype=np.float64)
    n = len(scores)
    if scores.shape != (n,) or centres.shape != (n, 3) or quats.shape != (n, 4):
        raise ScoreError(
            f"{path}: expected centres (G, 3), quaternions_wxyz (G, 4) and scores (G,) of one "
            f"G; got {centres.shape}, {quats.shape}, {scores.shape}"
        )
    if not (np.isfinite(centres).all() and np.isfinite(quats).all() and np.isfinite(scores).all()):
        raise ScoreError(f"{path}: NaN or infinite values")
    norms = np.linalg.norm(quats, axis=1)
    if n and np.abs(norms - 1.0).max() > 1e-3:
        raise ScoreError(
            f"{path}: quaternions_wxyz must be unit quaternions (norms {norms.min():.4f} to "
            f"{norms.max():.4f})"
        )
    order = np.argsort(-scores, kind="stable")
    if n and np.abs(norms - 1.0).max() > 1e-9:  # unit to float64 precision left as it is
        quats = quats / norms[:, None]
    empty = np.zeros((n, 2, 3))
    return Prediction(
        centres=centres[order],
        quaternions_wxyz=quats[order],
        widths=np.full(n, np.nan),
        scores=scores[order],
        contacts=empty,
        cos=np.full(n, np.nan),
        cloud=np.zeros((0, 3)),
        seconds=float("nan"),  # not measured here
    )


def prediction_files(folder: Path, ds: DataSet, split: str) -> dict[tuple[str, int], Path]:
    """The folder's prediction files by (object, view); each must name a view of `split`."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ScoreError(f"{folder}: not a folder of prediction files")
    views = {}
    for obj in ds.objects(split):
        n = len(read_npz(ds.views(obj["id"]), ("offsets",))["offsets"]) - 1
        views.update({(obj["id"], v): None for v in range(n)})
    found: dict[tuple[str, int], Path] = {}
    by_view = sorted(p for p in folder.iterdir() if p.is_dir() and AUTHORS_VIEW.fullmatch(p.name))
    if by_view:  # the authors' evaluator's output: view<v>/<shape>.npz
        files = [(p, (p.stem, int(d.name[4:]))) for d in by_view for p in sorted(d.glob("*.npz"))]
    else:
        files = []
        for path in sorted(folder.glob("*.npz")):
            match = FILE.fullmatch(path.name)
            if not match:
                raise ScoreError(f"{path}: name it <object>_v<view>.npz (or view<v>/<object>.npz)")
            files.append((path, (match["object"], int(match["view"]))))
    for path, key in files:
        if key not in views:
            raise ScoreError(
                f"{path}: {key[0]} view {key[1]} is not a view of {ds.root} ({split} split)"
            )
        found[key] = path
    if not found:
        raise ScoreError(f"{folder}: no <object>_v<view>.npz prediction files")
    return found


def score_set(
    folder: Path,
    data_root: Path,
    test_set: str,
    cfg: EvaluateConfig,
    radius: float,
    split: str = "test",
    workers: int = 1,
    progress: bool = False,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The evaluate stage's summary and per-view rows for the grasps in `folder` on the
    `split` views of `test_set` under `data_root` (the first cfg.views_per_object of each
    object when > 0, as the evaluate stage; a view without a file has no grasp)."""

    ds = DataSet(Path(data_root) / test_set)
    objects = ds.objects(split)
    if not objects:
        raise ScoreError(f"{ds.root}: no objects in its {split} split")
    files = prediction_files(folder, ds, split)
    views = []
    for obj in objects:
        raw = read_npz(ds.views(obj["id"]), ("points", "offsets"))
        n = len(raw["offsets"]) - 1
        for v in range(min(n, cfg.views_per_object) if cfg.views_per_object else n):
            path = files.get((obj["id"], v))
            pred = read_prediction(path) if path else read_prediction_empty()
            cleaned = clean_cloud(view_points(raw, v).astype(np.float64), **model_input(obj))
            views.append((obj, v, pred, cleaned))
    rows = []
    scored = simulate_views(ds, views, cfg, radius, workers, progress)
    for (obj, v, pred, _), (outcome, grasps, rate) in zip(views, scored, strict=True):
        row = _view_row(obj, v, pred, len(pred.scores), outcome, grasps, rate, cfg)
        row["file"] = bool((obj["id"], v) in files)
        rows.append(row)
    summary = aggregate(rows, cfg.ks)
    summary["inference_ms"] = None  # a method's own timing is not known here
    summary["test_set"] = f"synthetic-{split}" if test_set == "synthetic" else test_set
    summary["views_per_object"] = cfg.views_per_object
    summary["views_without_file"] = int(sum(not r["file"] for r in rows))
    summary["simulated"] = int(sum(r["simulated"] for r in rows))
    summary["sim_estimated"] = bool(summary["simulated"] < sum(r["grasps"] for r in rows))
    return summary, rows


def read_prediction_empty() -> Prediction:
    """A view the method left without a file: no grasp."""
    zeros = np.zeros((0, 3))
    return Prediction(
        centres=zeros,
        quaternions_wxyz=np.zeros((0, 4)),
        widths=np.zeros(0),
        scores=np.zeros(0),
        contacts=np.zeros((0, 2, 3)),
        cos=np.zeros(0),
        cloud=zeros,
        seconds=float("nan"),
    )
