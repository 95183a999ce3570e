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


# ---------------------------------------------------------------- the paper's claims

MARGIN = 0.05  # "the same" / "robust": within 5 points of success, fixed before any run


@dataclass(frozen=True)
class Runs:
    """Which runs a term reads: the metrics JSONs of `model` (every seed) on `test_set`
    ("synthetic-test" or "external") with these study fields (m, nn: None for the
    profile's own values, i.e. any)."""

    model: str
    test_set: str = "synthetic-test"
    variant: str = "full"
    fraction: float = 1.0
    m: int | None = None
    nn: int | None = None

    def matches(self, metrics: Mapping[str, Any]) -> bool:
        return (
            metrics.get("model") == self.model
            and metrics.get("test_set") == self.test_set
            and metrics.get("variant", "full") == self.variant
            and float(metrics.get("fraction", 1.0)) == self.fraction
            and (self.m is None or metrics.get("m") == self.m)
            and (self.nn is None or metrics.get("nn") == self.nn)
        )

    def __str__(self) -> str:
        what = [f"variant {self.variant}"] if self.variant != "full" else []
        what += [f"fraction {self.fraction:g}"] if self.fraction != 1.0 else []
        what += [f"{k} {v}" for k, v in (("M", self.m), ("nn", self.nn)) if v is not None]
        return f"{self.model}{' (' + ', '.join(what) + ')' if what else ''} on {self.test_set}"


@dataclass(frozen=True)
class Term:
    """coef x (the runs' per-object `metric` at top-k% `k`)."""

    coef: float
    runs: Runs
    metric: str = "sim_success"
    k: int | None = 10


@dataclass(frozen=True)
class PaperClaim:
    """A claim of the paper's experiments section, checked at each k of `ks`.

    terms(k): the linear combination of per-object metrics whose mean over objects is the
    statistic. kind "greater": the claim holds at k when the statistic's 95% interval lies
    above 0 (`verdict`); "same": when it lies within +- MARGIN, does not hold when it lies
    wholly outside, inconclusive otherwise. Over its ks (`combine`): holds when it holds at
    every k, does not hold when it fails at one, inconclusive otherwise."""

    id: str
    text: str
    section: str
    terms: Any  # Callable[[int], tuple[Term, ...]]
    ks: tuple[int, ...] = (10, 30, 50, 100)
    kind: str = "greater"

    def __post_init__(self) -> None:
        if self.kind not in ("greater", "same"):
            raise ValueError(f"claim {self.id}: kind must be 'greater' or 'same'")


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


def check_paper_claim(
    claim: PaperClaim, metrics: Sequence[Mapping[str, Any]], **kwargs: Any
) -> dict[str, Any]:
    """The claims table's row of one claim: per k the estimate, its interval and verdict,
    and the combined verdict; "not measured" (with the reason) when a term has no runs."""
    rows = []
    for k in claim.ks:
        try:
            parts = [term_values(metrics, t) for t in claim.terms(k)]
        except LookupError as err:
            return {"id": claim.id, "claim": claim.text, "section": claim.section,
                    "verdict": "not measured", "reason": str(err), "per_k": []}  # fmt: skip
        objects = parts[0][0]
        if any(o != objects for o, _ in parts):
            raise ValueError(f"claim {claim.id}: its terms cover other test objects")
        try:
            estimate, low, high = combination_bootstrap(
                [(t.coef, v) for t, (_, v) in zip(claim.terms(k), parts, strict=True)], **kwargs
            )
        except ValueError:  # no test object where every run has grasps: no evidence at k
            rows.append({"k": k, "estimate": None, "low": None, "high": None,
                         "verdict": INCONCLUSIVE})  # fmt: skip
            continue
        rule = verdict(low, high, 0.0) if claim.kind == "greater" else same_verdict(low, high)
        rows.append({"k": k, "estimate": estimate, "low": low, "high": high, "verdict": rule})
    return {
        "id": claim.id,
        "claim": claim.text,
        "section": claim.section,
        "kind": claim.kind,
        "verdict": combine([r["verdict"] for r in rows]),
        "per_k": rows,
    }


def _beats(a: Runs, b: Runs, metric: str = "sim_success") -> Any:
    return lambda k: (Term(1.0, a, metric, k), Term(-1.0, b, metric, k))


def _gain_minus_gain(a1: Runs, a0: Runs, b1: Runs, b0: Runs) -> Any:
    """(a1 - a0) - (b1 - b0): a's gain exceeds b's."""
    return lambda k: (Term(1.0, a1, k=k), Term(-1.0, a0, k=k), Term(-1.0, b1, k=k),
                      Term(1.0, b0, k=k))  # fmt: skip


def _drop_minus_drop(a: Runs, b: Runs) -> Any:
    """(b@10 - b@k) - (a@10 - a@k): b loses more than a from the top 10% to the top k%."""
    return lambda k: (Term(1.0, b, k=10), Term(-1.0, b, k=k), Term(-1.0, a, k=10),
                      Term(1.0, a, k=k))  # fmt: skip


PROC, EXT = "synthetic-test", "external"
L2G, GPNET = Runs("l2g"), Runs("gpnet")
L2G_DECO, GPNET_DECO = Runs("l2g_deco"), Runs("gpnet_deco")


def _on(r: Runs, test_set: str = PROC, **kw: Any) -> Runs:
    return Runs(r.model, test_set, kw.get("variant", "full"), kw.get("fraction", 1.0))


PAPER_CLAIMS: tuple[PaperClaim, ...] = (
    PaperClaim("l2g>gpnet", "L2G beats GPNet at every k (simulation success)", "Table I",
               _beats(L2G, GPNET)),
    PaperClaim("l2g_deco>gpnet_deco", "L2G+DeCo beats GPNet+DeCo at every k", "Table I",
               _beats(L2G_DECO, GPNET_DECO)),
    PaperClaim("l2g_coverage>gpnet", "L2G covers more of the positive grasps than GPNet at "
               "every k", "Table I", _beats(L2G, GPNET, "coverage")),
    PaperClaim("deco_helps_l2g", "DeCo improves L2G's simulation success at every k "
               "(extended test set)", "Table I", _beats(L2G_DECO, L2G)),
    PaperClaim("deco_helps_gpnet", "DeCo improves GPNet's simulation success at every k",
               "Table I", _beats(GPNET_DECO, GPNET)),
    PaperClaim("l2g_keeps_success", "as k grows GPNet's success drops more than L2G's "
               "(from the top 10% to the top k%)", "Table I", _drop_minus_drop(L2G, GPNET),
               ks=(30, 50, 100)),
    PaperClaim("fps<l2g", "FPS in place of the learned sampler is below L2G at every k",
               "Sampling ablation", _beats(L2G, _on(L2G, variant="fps"))),
    PaperClaim("no_proj<l2g", "L2G w/o proj is below L2G at the top 10, 30 and 50%",
               "Sampling ablation", _beats(L2G, _on(L2G, variant="no_proj")), ks=(10, 30, 50)),
    PaperClaim("no_proj=l2g@100", "L2G w/o proj equals L2G on all grasps (100%)",
               "Sampling ablation", _beats(L2G, _on(L2G, variant="no_proj")), ks=(100,),
               kind="same"),
    PaperClaim("l2g>=no_sample", "L2G is equal to or better than no-sample at the top 50% "
               "and 100%", "Sampling ablation", _beats(L2G, _on(L2G, variant="no_sample")),
               ks=(50, 100)),
    PaperClaim("l2g@0.25>gpnet@1", "L2G trained on 0.25 of the data beats GPNet on all of "
               "it", "Sample complexity", _beats(_on(L2G, fraction=0.25), GPNET)),
    PaperClaim("l2g_deco@0.5>gpnet_deco@1", "L2G+DeCo on 0.5 of the data beats GPNet+DeCo "
               "on all of it", "Sample complexity",
               _beats(_on(L2G_DECO, fraction=0.5), GPNET_DECO)),
    PaperClaim("l2g>gpnet_unseen", "L2G beats GPNet on the unseen set at every k",
               "Generalization", _beats(_on(L2G, EXT), _on(GPNET, EXT))),
    PaperClaim("l2g_deco>gpnet_deco_unseen", "L2G+DeCo beats GPNet+DeCo on the unseen set "
               "at every k", "Generalization", _beats(_on(L2G_DECO, EXT), _on(GPNET_DECO, EXT))),
    PaperClaim("deco_helps_gpnet_more_unseen", "on the unseen set DeCo helps GPNet more than "
               "L2G", "Generalization", _gain_minus_gain(_on(GPNET_DECO, EXT), _on(GPNET, EXT),
                                                         _on(L2G_DECO, EXT), _on(L2G, EXT))),
)  # fmt: skip

NOT_REPRODUCED = (
    ("Table I, single-view test set", "the ShapeNetSem-8 test set of GPNet's paper (one fixed "
     "view per object) belongs to their data; the suite's procedural test set has only its "
     "extended form (every view a test sample)"),
    ("Table I, GraspNet row", "GraspNet (a VAE grasp sampler with a refinement network) is "
     "not part of this suite"),
    ("Table II (right), YCB-76", "YCB meshes cannot be downloaded here; the external set of "
     "pybullet_data meshes stands in for YCB-8 (Table II of reports/tables.md)"),
    ("Table III, robot trials", "the suite has no robot; its trials are the simulated ones"),
)  # fmt: skip


@dataclass(frozen=True)
class TimingClaim:
    """`fast` is 10^threshold times faster than `slow`: the mean over the timing study's
    clouds of log10(slow's time / fast's time), paired by cloud, above threshold."""

    id: str
    text: str
    fast: str
    slow: str
    threshold: float


TIMING_CLAIMS = (
    TimingClaim("l2g<<gpnet", "L2G is two orders of magnitude faster than GPNet (inference "
                "per shape, raw cloud to grasps)", "l2g", "gpnet", 2.0),
)  # fmt: skip


def check_timing_claim(
    claim: TimingClaim, timing: Mapping[str, Any] | None, **kwargs: Any
) -> dict[str, Any]:
    """The claims table's row of a timing claim from reports/timing.json (its per-cloud
    "ms" lists)."""
    row = {"id": claim.id, "claim": claim.text, "section": "Time complexity", "kind": "ratio"}
    models = (timing or {}).get("models", {})
    if claim.fast not in models or claim.slow not in models:
        return {**row, "verdict": "not measured", "reason": "no timing of both models",
                "per_k": []}  # fmt: skip
    fast, slow = (np.asarray(models[m]["ms"], float) for m in (claim.fast, claim.slow))
    estimate, low, high = bootstrap(fast, slow, "log10_ratio", **kwargs)
    rule = verdict(low, high, claim.threshold)
    return {**row, "threshold": claim.threshold, "verdict": rule,
            "per_k": [{"k": None, "estimate": estimate, "low": low, "high": high,
                       "verdict": rule}]}  # fmt: skip


RULES = (
    "Each claim is a statistic of per-test-object metrics (a difference of simulation "
    "success or coverage between runs, in points), with a 95% percentile-bootstrap interval "
    "over test objects (and over seeds where there are several: each resampled object takes "
    "a random seed of each run), 2000 resamples from a fixed seed. A 'greater' claim holds "
    "at a k when the whole interval lies above 0, does not hold when it lies wholly below, "
    f"and is inconclusive otherwise; a 'same' claim holds when the interval lies within "
    f"+-{100 * MARGIN:.0f} points, does not hold when it lies wholly outside, and is "
    "inconclusive otherwise. A claim over several k holds when it holds at every k, does "
    "not hold when it fails at one, and is inconclusive otherwise. A timing claim compares "
    "log10 of the time ratio per cloud (the timing study's clouds) with its threshold by the "
    "'greater' rule. The rules and the claims were written before any run; nothing is "
    "tuned on the test sets."
)


def claims_markdown(rows: Sequence[Mapping[str, Any]], profile: str, commit: str) -> str:
    """reports/claims.md: every claim's figures, interval and verdict, then the results this
    suite does not reproduce."""
    lines = [
        "# The paper's claims, checked",
        "",
        f"Profile `{profile}`, commit `{commit}`. Written by the `report` stage from "
        "reports/metrics/*.json and reports/timing.json.",
        "",
        RULES,
        "",
        "| claim | section | k | ours | 95% interval | at k | verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        if not row["per_k"]:
            lines.append(f"| {row['claim']} | {row['section']} | | | | | {row['verdict']} "
                         f"({row.get('reason', '')}) |")  # fmt: skip
            continue
        scale, unit = (1.0, "") if row.get("kind") == "ratio" else (100.0, " pts")
        for i, r in enumerate(row["per_k"]):
            first = i == 0
            if r["estimate"] is None:
                ours, interval = "no object with grasps from every run", ""
            else:
                ours = f"{scale * r['estimate']:+.2f}{unit}"
                interval = f"[{scale * r['low']:+.2f}, {scale * r['high']:+.2f}]"
            lines.append(
                f"| {row['claim'] if first else ''} | {row['section'] if first else ''} | "
                f"{'' if r['k'] is None else str(r['k']) + '%'} | {ours} | {interval} | "
                f"{r['verdict']} | {row['verdict'] if first else ''} |"
            )
    lines += ["", "## Not reproduced", ""]
    lines += [f"- {what}: {why}." for what, why in NOT_REPRODUCED]
    return "\n".join(lines) + "\n"


def all_claims(
    metrics: Sequence[Mapping[str, Any]], timing: Mapping[str, Any] | None, **kwargs: Any
) -> list[dict[str, Any]]:
    """The rows of every paper claim and timing claim."""
    rows = [check_paper_claim(c, metrics, **kwargs) for c in PAPER_CLAIMS]
    return rows + [check_timing_claim(c, timing, **kwargs) for c in TIMING_CLAIMS]
