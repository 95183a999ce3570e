"""The paper's claims checked against our metrics, with a verdict rule fixed in advance.

A claim compares two quantities measured per test object: a model's metric (say simulation
success@10 of L2G) and another's (GPNet's), or a metric and a threshold. Its statistic is
the mean over objects of the paired difference a - b (`difference`) or of log10(b / a)
(`log10_ratio`, for "two orders of magnitude faster": a, b are times), and it holds when the
statistic exceeds the claim's `threshold`.

Uncertainty: a percentile bootstrap over test objects (resampled with replacement, paired),
and over seeds where there are several (each resampled object takes a seed drawn at random
for each side), `n_boot` resamples from a fixed seed, so the verdict is reproducible.

Verdict rule, written down before any number is seen:
- "holds" when the whole 95% interval lies above the threshold;
- "does not hold" when it lies wholly below;
- "inconclusive" when it contains the threshold (the difference is within the spread).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

STATISTICS = ("difference", "log10_ratio")
HOLDS, FAILS, INCONCLUSIVE = "holds", "does not hold", "inconclusive"


@dataclass(frozen=True)
class Claim:
    """One claim: `text` as the paper states it; `statistic` over the paired per-object values
    of the two sides must exceed `threshold`."""

    id: str
    text: str
    statistic: str = "difference"
    threshold: float = 0.0

    def __post_init__(self) -> None:
        if self.statistic not in STATISTICS:
            raise ValueError(f"claim {self.id}: statistic must be one of {STATISTICS}")


def per_object(
    metrics: Sequence[Mapping[str, Any]], metric: str, k: int | None = None
) -> tuple[list[str], np.ndarray]:
    """(objects, values (S, O)) from the metrics JSONs of one model's S seeds on one test set:
    metric is "sim_success", "rule_success", "coverage" ... at top-k% `k`, or
    "random_candidate"; NaN where an object has no value (no view with a grasp)."""
    if not metrics:
        raise ValueError("per_object: no metrics")
    objects = sorted(metrics[0]["objects"])
    values = np.full((len(metrics), len(objects)), np.nan)
    for s, m in enumerate(metrics):
        if sorted(m["objects"]) != objects:
            raise ValueError(f"per_object: seed {m.get('seed')} has other test objects")
        for o, obj in enumerate(objects):
            entry = m["objects"][obj][metric]
            value = entry["success"] if metric == "random_candidate" else entry[str(k)]
            values[s, o] = np.nan if value is None else value
    return objects, values


def _statistic(a: np.ndarray, b: np.ndarray, kind: str) -> np.ndarray:
    if kind == "difference":
        return (a - b).mean(axis=-1)
    return np.log10(b / a).mean(axis=-1)


def bootstrap(
    a: np.ndarray,
    b: np.ndarray,
    statistic: str = "difference",
    n_boot: int = 2000,
    seed: int = 0,
    level: float = 0.95,
) -> tuple[float, float, float]:
    """(estimate, low, high) of the statistic of paired per-object values a, b: (S_a, O) and
    (S_b, O) (or (O,)); objects with a NaN on either side in any seed are left out."""
    a, b = np.atleast_2d(np.asarray(a, float)), np.atleast_2d(np.asarray(b, float))
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"bootstrap: {a.shape[1]} vs {b.shape[1]} objects")
    keep = np.isfinite(a).all(0) & np.isfinite(b).all(0)
    a, b = a[:, keep], b[:, keep]
    if a.shape[1] == 0:
        raise ValueError("bootstrap: no object with values on both sides")
    estimate = float(_statistic(a.mean(0), b.mean(0), statistic))
    rng = np.random.default_rng(seed)
    n = a.shape[1]
    pick = rng.integers(0, n, size=(n_boot, n))
    seed_a = rng.integers(0, a.shape[0], size=(n_boot, n))
    seed_b = rng.integers(0, b.shape[0], size=(n_boot, n))
    stats = _statistic(a[seed_a, pick], b[seed_b, pick], statistic)
    tail = (1.0 - level) / 2.0
    low, high = np.quantile(stats, [tail, 1.0 - tail])
    return estimate, float(low), float(high)


def verdict(low: float, high: float, threshold: float) -> str:
    """The rule of the module docstring."""
    if low > threshold:
        return HOLDS
    if high < threshold:
        return FAILS
    return INCONCLUSIVE


def check(claim: Claim, a: np.ndarray, b: np.ndarray, **kwargs: Any) -> dict[str, Any]:
    """One row of the claims table: the claim, our estimate, its interval and the verdict."""
    estimate, low, high = bootstrap(a, b, claim.statistic, **kwargs)
    return {
        "id": claim.id,
        "claim": claim.text,
        "statistic": claim.statistic,
        "threshold": claim.threshold,
        "estimate": estimate,
        "low": low,
        "high": high,
        "verdict": verdict(low, high, claim.threshold),
    }
