"""What the report's tables share: the tables and blocks they show, the variants of a run's
figures, the models' order, a mean and spread over seeds and how a cell prints it."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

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


def variant_block(run: dict[str, Any], source: str | None) -> dict[str, Any]:
    """A run's figures for one variant. A run evaluated at the authors' threshold itself
    (GPNet, or an L2G model whose calibrated threshold is 0.5) has no separate block."""
    if source is None:
        return run
    if source == "authors_threshold":
        return run.get(source) or run
    return run[source]


def view_counts(runs: Sequence[dict[str, Any]]) -> dict[str, list[float]]:
    """Per run: its views without a grasp (after the score filter) and the grasps it keeps
    per view (mean over views), the two figures beside each row of the tables, the same at
    the authors' threshold, and the score threshold the run was evaluated at."""
    authors = [variant_block(r, "authors_threshold") for r in runs]
    return {
        "views_without_grasps": [float(r["views_without_grasps"]) for r in runs],
        "grasps_per_view": [float(r["grasps_per_view"]["mean"]) for r in runs],
        "views_without_grasps_authors": [float(a["views_without_grasps"]) for a in authors],
        "grasps_per_view_authors": [float(a["grasps_per_view"]["mean"]) for a in authors],
        "score_min": [float(r.get("score_min", 0.5)) for r in runs],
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
