"""What the report's tables share: the tables and blocks they show, the variants of a run's
figures, the models' order, a mean and spread over seeds and how a cell prints it."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from l2g.config import AUTHORS_SCORE_MIN
from l2g.report.names import ORDER

TABLES = (
    ("Table I", "synthetic-test", "procedural test set (ShapeNetSem-8-like, held-out objects)"),
    ("Table II", "external", "external unseen set (pybullet_data meshes in resting poses)"),
)


def set_titles(data_root: Path) -> dict[str, str]:
    """The tables' titles of the sets imported from the released layout (their manifests
    say so), by test set; the generated sets keep TABLES' titles."""
    titles = {}
    for test_set, role in (("synthetic-test", "synthetic"), ("external", "external")):
        path = Path(data_root) / role / "manifest.json"
        manifest = json.loads(path.read_text()) if path.is_file() else {}
        if manifest.get("kind") == "released":
            source = Path(manifest["config"]["source"]).name
            titles[test_set] = (
                f"released {source}, every shape a test object"
                if manifest["config"].get("test_only")
                else f"released {source}, the shapes of its test list"
            )
    return titles


def tables(titles: Mapping[str, str] | None = None) -> tuple[tuple[str, str, str], ...]:
    """TABLES with the titles of `titles` (set_titles) in place of theirs."""
    titles = titles or {}
    return tuple((t, test_set, titles.get(test_set, title)) for t, test_set, title in TABLES)


BLOCKS = (
    ("sim_success", "simulation success@k"),
    ("rule_success", "rule-based success@k"),
    ("coverage", "coverage@k"),
)


# The tables' variants: metric suffix -> where in a metrics JSON its figures are.
VARIANT_SOURCES = (("", None), ("_zero", "counted_as_zero"), ("_authors", "authors_threshold"))


def model_order(models: set[str]) -> list[str]:
    return sorted(models, key=lambda m: (ORDER.index(m) if m in ORDER else len(ORDER), m))


def mean_std(values: Sequence[float | None]) -> tuple[float | None, float | None, int]:
    vals = [v for v in values if v is not None]
    if not vals:
        return None, None, 0
    return float(np.mean(vals)), float(np.std(vals)) if len(vals) > 1 else 0.0, len(vals)


def at_authors(run: dict[str, Any]) -> dict[str, Any] | None:
    """A run's figures at the authors' score threshold, AUTHORS_SCORE_MIN: its
    "authors_threshold" block where that was made at it, the run itself where it was
    evaluated at it; None otherwise (a run cut higher, or metrics whose block was made at a
    profile's lower evaluate.score_min, as before the block was fixed at 0.5)."""
    block = run.get("authors_threshold")
    if block and float(block.get("score_min", -1.0)) == AUTHORS_SCORE_MIN:
        return block
    if float(run.get("score_min", AUTHORS_SCORE_MIN)) == AUTHORS_SCORE_MIN:
        return run
    return None


def authors_missing(run: dict[str, Any]) -> str:
    """Why a run has no figures at the authors' threshold (at_authors is None)."""
    cut = float(run.get("score_min", AUTHORS_SCORE_MIN))
    if cut > AUTHORS_SCORE_MIN:
        return f"its predictions were cut at {cut:g}, above {AUTHORS_SCORE_MIN:g}"
    block = run.get("authors_threshold")
    if block:
        return (f"evaluated at {cut:g}; its second block is at {float(block['score_min']):g}, "
                f"not {AUTHORS_SCORE_MIN:g}")  # fmt: skip
    return f"evaluated at {cut:g}, with no figures at {AUTHORS_SCORE_MIN:g} in its metrics"


def variant_block(run: dict[str, Any], source: str | None) -> dict[str, Any] | None:
    """A run's figures for one variant (`at_authors` for "authors_threshold": None where the
    run has none at 0.5)."""
    if source is None:
        return run
    if source == "authors_threshold":
        return at_authors(run)
    return run[source]


def zero_value(run: dict[str, Any], metric: str, k: str) -> float | None:
    """`metric` @k of a run with a view without a grasp counted as zero, as the claims
    define it: the mean over test objects of each object's mean over its views (objects not
    scored, as coverage without annotations, left out); the pooled figure where a file has
    no per-object entries (with equal views per object, the same number)."""
    pooled = (run.get("counted_as_zero") or {}).get(metric, {}).get(k)
    entries = [
        e.get("counted_as_zero", {}).get(metric) for e in (run.get("objects") or {}).values()
    ]
    if not entries or any(e is None for e in entries):
        return pooled
    values = [e.get(k) for e in entries if e.get(k) is not None]
    return float(np.mean(values)) if values else None


def view_counts(runs: Sequence[dict[str, Any]]) -> dict[str, list[float | None]]:
    """Per run: its views without a grasp (after the score filter) and the grasps it keeps
    per view (mean over views), the two figures beside each row of the tables, the same at
    the authors' threshold (None where a run has none there), and the score threshold the
    run was evaluated at."""
    authors = [at_authors(r) for r in runs]
    return {
        "views_without_grasps": [float(r["views_without_grasps"]) for r in runs],
        "grasps_per_view": [float(r["grasps_per_view"]["mean"]) for r in runs],
        "views_without_grasps_authors": [
            None if a is None else float(a["views_without_grasps"]) for a in authors
        ],
        "grasps_per_view_authors": [
            None if a is None else float(a["grasps_per_view"]["mean"]) for a in authors
        ],
        "score_min": [float(r.get("score_min", AUTHORS_SCORE_MIN)) for r in runs],
    }


def count_text(mean: float | None, std: float | None, seeds: int, digits: int = 1) -> str:
    if mean is None:
        return "-"
    text = f"{mean:.{digits}f}"
    return f"{text} ± {std:.{digits}f}" if seeds > 1 else text


def pct_text(mean: float | None, std: float | None, seeds: int) -> str:
    if mean is None:
        return "-"
    text = f"{100 * mean:.1f}"
    return f"{text} ± {100 * std:.1f}" if seeds > 1 else text
