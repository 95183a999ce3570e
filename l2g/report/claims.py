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

import math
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


POWER = 0.8  # the power the detectable difference is stated at


def detectable(low: float, high: float, level: float = 0.95, power: float = POWER) -> float:
    """The smallest true difference this test would find (interval wholly above 0) with
    probability `power`, at the spread its own bootstrap interval shows: with the
    interval's standard error se = (high - low) / (2 z_(1+level)/2), (z_(1+level)/2 +
    z_power) x se (2.80 se at 95% and 80%). A claim whose effect is smaller than this is
    left inconclusive by a test set of this size."""
    from statistics import NormalDist

    z_level = NormalDist().inv_cdf(0.5 + level / 2.0)
    se = (high - low) / (2.0 * z_level)
    return float((z_level + NormalDist().inv_cdf(power)) * se)


def objects_to_decide(
    estimate: float, low: float, high: float, objects: int, bound: float = 0.0, same: bool = False
) -> int | None:
    """The test objects at which an effect of this estimate's size would be decided with
    probability POWER: the detectable difference shrinks as 1 / sqrt(objects), so it reaches
    the estimate's distance from the verdict's bound (`bound`: 0 for a 'greater' claim, a
    timing claim's threshold; with `same`, +-MARGIN) at objects x (detectable / distance)^2.
    A projection from this test set's spread, not a promise; None when the estimate sits on
    the bound (no size decides it)."""
    distance = abs(abs(estimate) - MARGIN) if same else abs(estimate - bound)
    if distance <= 1e-12 or objects < 1:
        return None
    return int(math.ceil(objects * (detectable(low, high) / distance) ** 2))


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


# ---------------------------------------------------------------- the paper's claims

MARGIN = 0.05  # "the same" / "robust": within 5 points of success, fixed before any run


STUDIES = ("main", "reference", "ablation", "robustness", "fractions")


def study_of(metrics: Mapping[str, Any]) -> str:
    """The study a metrics JSON belongs to; files written before the studies are "main"."""
    return metrics.get("study", "main")


@dataclass(frozen=True)
class Runs:
    """Which runs a term reads: the metrics JSONs of `model` (every seed) on `test_set`
    ("synthetic-test" or "external") of `study` (STUDIES) with these study fields (m, nn:
    None for any, e.g. the profile's own values)."""

    model: str
    test_set: str = "synthetic-test"
    variant: str = "full"
    fraction: float = 1.0
    m: int | None = None
    nn: int | None = None
    study: str = "main"

    def matches(self, metrics: Mapping[str, Any]) -> bool:
        return (
            metrics.get("model") == self.model
            and metrics.get("test_set") == self.test_set
            and study_of(metrics) == self.study
            and metrics.get("variant", "full") == self.variant
            and float(metrics.get("fraction", 1.0)) == self.fraction
            and (self.m is None or metrics.get("m") == self.m)
            and (self.nn is None or metrics.get("nn") == self.nn)
        )

    def __str__(self) -> str:
        what = [f"{self.study} study"] if self.study != "main" else []
        what += [f"variant {self.variant}"] if self.variant != "full" else []
        what += [f"fraction {self.fraction:g}"] if self.fraction != 1.0 else []
        what += [f"{k} {v}" for k, v in (("M", self.m), ("nn", self.nn)) if v is not None]
        return f"{self.model}{' (' + ', '.join(what) + ')' if what else ''} on {self.test_set}"


SWEPT = {"m": "M", "nn": "nn"}  # the robustness study's keys and how the paper names them


def sweep_defaults(
    metrics: Sequence[Mapping[str, Any]], model: str, test_set: str = "synthetic-test"
) -> dict[str, int]:
    """{"m": ..., "nn": ...} of `model`'s reference runs: the default values the robustness
    study sweeps away from, one at a time."""
    ref = Runs(model, test_set, study="reference")
    runs = [m for m in metrics if ref.matches(m)]
    if not runs:
        raise LookupError(f"no runs of {ref} in the metrics")
    values = {(r.get("m"), r.get("nn")) for r in runs}
    if len(values) != 1 or None in next(iter(values)):
        raise LookupError(f"the runs of {ref} do not name one m and nn: {values}")
    ((m, nn),) = values
    return {"m": int(m), "nn": int(nn)}


def swept_values(
    metrics: Sequence[Mapping[str, Any]], model: str, key: str, test_set: str = "synthetic-test"
) -> list[int]:
    """The values of `key` ("m" or "nn") that `model`'s robustness runs sweep (the other key
    at its default, `sweep_defaults`), sorted, the default left out."""
    defaults = sweep_defaults(metrics, model, test_set)
    other = {k: v for k, v in defaults.items() if k != key}
    runs = Runs(model, test_set, study="robustness", **other)
    values = sorted({int(m[key]) for m in metrics if runs.matches(m)} - {defaults[key]})
    if not values:
        raise LookupError(f"no runs of {runs} sweeping {SWEPT[key]}")
    return values


@dataclass(frozen=True)
class Term:
    """coef x (the runs' per-object `metric` at top-k% `k`)."""

    coef: float
    runs: Runs
    metric: str = "sim_success"
    k: int | None = 10


@dataclass(frozen=True)
class Point:
    """One setting a claim is checked at: `label` names it in the claims table ("" for a
    claim at one setting, "M 50", "fraction 0.25" ... for one over swept values) and
    terms(k) gives its terms at top-k%."""

    label: str
    terms: Any  # Callable[[int], tuple[Term, ...]]


@dataclass(frozen=True)
class PaperClaim:
    """A claim of the paper's experiments section, checked at each k of `ks`.

    terms(k): the linear combination of per-object metrics whose mean over objects is the
    statistic. kind "greater": the claim holds at k when the statistic's 95% interval lies
    above 0 (`verdict`); "same": when it lies within +- MARGIN, does not hold when it lies
    wholly outside, inconclusive otherwise. Over its ks (`combine`): holds when it holds at
    every k, does not hold when it fails at one, inconclusive otherwise.

    A claim over swept values (M, nn, training fraction) has `over` in place of `terms`:
    over(metrics) gives its Points, one per value present in the metrics (which values a
    study sweeps is the profile's choice), or raises LookupError when the study has no runs;
    the claim is checked at every point and k, and `combine` goes over all of them."""

    id: str
    text: str
    section: str
    terms: Any = None  # Callable[[int], tuple[Term, ...]]
    ks: tuple[int, ...] = (10, 30, 50, 100)
    kind: str = "greater"
    over: Any = None  # Callable[[Sequence[Mapping[str, Any]]], list[Point]]

    def __post_init__(self) -> None:
        if self.kind not in ("greater", "same"):
            raise ValueError(f"claim {self.id}: kind must be 'greater' or 'same'")
        if (self.terms is None) == (self.over is None):
            raise ValueError(f"claim {self.id}: give either terms or over")

    def points(self, metrics: Sequence[Mapping[str, Any]]) -> list[Point]:
        """The settings the claim is checked at, given the metrics."""
        return self.over(metrics) if self.over is not None else [Point("", self.terms)]


def same_verdict(low: float, high: float, margin: float = MARGIN) -> str:
    """The "same" rule: the interval within +- margin, wholly outside, or across a bound."""
    if -margin <= low and high <= margin:
        return HOLDS
    if low > margin or high < -margin:
        return FAILS
    return INCONCLUSIVE


def combine(verdicts: Sequence[str]) -> str:
    """A claim over several k: holds at every k, fails at one, else inconclusive."""
    if verdicts and all(v == HOLDS for v in verdicts):
        return HOLDS
    if FAILS in verdicts:
        return FAILS
    return INCONCLUSIVE


def combination_bootstrap(
    terms: Sequence[tuple[float, np.ndarray]],
    n_boot: int = 2000,
    seed: int = 0,
    level: float = 0.95,
) -> tuple[float, float, float]:
    """(estimate, low, high) of mean over objects of sum_i coef_i x values_i, each values_i
    (S_i, O) per seed and object (the same objects in the same order); objects with a NaN
    in any term are left out; the bootstrap resamples objects and, for each term and
    resampled object, one of its seeds (as `bootstrap`)."""
    mats = [np.atleast_2d(np.asarray(v, float)) for _, v in terms]
    if not mats or len({m.shape[1] for m in mats}) != 1:
        raise ValueError("combination_bootstrap: the terms must cover the same objects")
    keep = np.logical_and.reduce([np.isfinite(m).all(0) for m in mats])
    mats = [m[:, keep] for m in mats]
    n = int(keep.sum())
    if n == 0:
        raise ValueError("combination_bootstrap: no object with a value in every term")
    coefs = [c for c, _ in terms]
    estimate = float(sum(c * m.mean(0) for c, m in zip(coefs, mats, strict=True)).mean())
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, n, size=(n_boot, n))
    total = np.zeros((n_boot, n))
    for c, m in zip(coefs, mats, strict=True):
        total += c * m[rng.integers(0, m.shape[0], size=(n_boot, n)), pick]
    tail = (1.0 - level) / 2.0
    low, high = np.quantile(total.mean(1), [tail, 1.0 - tail])
    return estimate, float(low), float(high)


def term_values(metrics: Sequence[Mapping[str, Any]], term: Term) -> tuple[list[str], np.ndarray]:
    """(objects, (S, O)) of one term from every metrics JSON it matches."""
    runs = sorted((m for m in metrics if term.runs.matches(m)), key=lambda m: m.get("seed", 0))
    if not runs:
        raise LookupError(f"no runs of {term.runs} in the metrics")
    return per_object(runs, term.metric, term.k)


def _kept(parts: Sequence[tuple[list[str], np.ndarray]]) -> int:
    """The test objects a combination's bootstrap keeps: a value in every term and seed."""
    finite = [np.isfinite(np.atleast_2d(v)).all(0) for _, v in parts]
    return int(np.logical_and.reduce(finite).sum())


def _not_measured(claim: PaperClaim, reason: str) -> dict[str, Any]:
    return {"id": claim.id, "claim": claim.text, "section": claim.section, "kind": claim.kind,
            "verdict": "not measured", "reason": reason, "per_k": []}  # fmt: skip


def check_paper_claim(
    claim: PaperClaim, metrics: Sequence[Mapping[str, Any]], **kwargs: Any
) -> dict[str, Any]:
    """The claims table's row of one claim: per point and k ("at": the point's label) the
    estimate, its interval and verdict, and the combined verdict; "not measured" (with the
    reason) when the claim has no point or a term has no runs."""
    try:
        points = claim.points(metrics)
    except LookupError as err:
        return _not_measured(claim, str(err))
    rows = []
    for point in points:
        for k in claim.ks:
            terms, parts, missing = point.terms(k), [], []
            for term in terms:
                try:
                    parts.append(term_values(metrics, term))
                except LookupError as err:
                    missing.append(str(err))
            if missing:
                return _not_measured(claim, "; ".join(dict.fromkeys(missing)))
            objects = parts[0][0]
            if any(o != objects for o, _ in parts):
                raise ValueError(f"claim {claim.id}: its terms cover other test objects")
            row = {"at": point.label, "k": k}
            try:
                estimate, low, high = combination_bootstrap(
                    [(t.coef, v) for t, (_, v) in zip(terms, parts, strict=True)], **kwargs
                )
            except ValueError:  # no test object where every run has grasps: no evidence at k
                rows.append({**row, "estimate": None, "low": None, "high": None,
                             "verdict": INCONCLUSIVE})  # fmt: skip
                continue
            rule = verdict(low, high, 0.0) if claim.kind == "greater" else same_verdict(low, high)
            kept, same = _kept(parts), claim.kind != "greater"
            decide = objects_to_decide(estimate, low, high, kept, same=same)
            rows.append({**row, "estimate": estimate, "low": low, "high": high,
                         "detectable": detectable(low, high), "objects": kept,
                         "to_decide": decide, "verdict": rule})  # fmt: skip
    return {
        "id": claim.id,
        "claim": claim.text,
        "section": claim.section,
        "kind": claim.kind,
        "verdict": combine([r["verdict"] for r in rows]),
        "per_k": rows,
    }
