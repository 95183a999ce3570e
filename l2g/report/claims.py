"""The paper's claims checked against our metrics, with a verdict rule fixed in advance.

The statistic. A model's success (or coverage) @k on a test object is the mean over the
object's views of the share of its top-k% grasps that succeed, a view without a grasp
counting as 0: a model that proposes nothing has failed, on either side of a comparison, and
every object is kept. (The authors' variant, views without a grasp left out, is reported
beside each row and decides nothing.) A claim's row is a linear combination of such
per-object values of the runs it compares (say L2G's @10 less GPNet's @10), its estimate
the mean over the test objects, its standard error the bootstrap's by the design's units
(l2g.report.resampling: stratified by category, clustered by source mesh, seeds drawn
whole), and its interval estimate +- t_(0.975, df) x se.

A row's rule (`Rule`): it holds when the true value lies in (lo, hi) — above 0 ("greater"),
within +-MARGIN ("same"), above -MARGIN ("at_least": equal to or better than), below
+MARGIN ("at_most": no more than minimal) — each finite end a one-sided t test at ALPHA =
2.5%. p_hold is the larger p of the tests that the value lies inside (two one-sided tests
for "same"); p_fail the p of the test that it lies beyond an end (the smaller of the two,
doubled, for "same").

A claim over R rows (several k, swept values, metrics; `combine`): it holds when every row
holds (an intersection-union test: a false "holds" needs its false row to pass at 2.5%, so
the rate is at most 2.5% whatever the other rows and their dependence); it does not hold
when a row fails after a Holm correction over the claim's R rows (family-wise 2.5%: a
false "does not hold", every row true, at most 2.5% under any dependence); else it is
inconclusive. tests/test_claim_rule.py simulates both rates for every claim shape.

MARGIN, "the same" on the paper's own scale (`paper_scale_margin`): between the largest
difference the paper calls minimal and the smallest it calls clear.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from l2g.report import paper_figures
from l2g.report.evidence import (
    ALPHA,
    PAPER_TESTS,
    Components,
    components,
    detectable,
    objects_to_decide,
    power,
    t_quantile,
)
from l2g.report.resampling import N_BOOT, Estimate, bootstrap, design_of

HOLDS, FAILS, INCONCLUSIVE, NOT_MEASURED = "holds", "does not hold", "inconclusive", "not measured"
LEVEL = 1.0 - 2.0 * ALPHA  # the intervals shown: 95%, the rows' one-sided tests at 2.5%
KINDS = ("greater", "same", "at_least", "at_most")


def paper_scale_margin() -> tuple[float, float, float]:
    """(minimal, clear, margin) in success, from the paper's own words and figures: DeCo's
    effect on L2G "appears minimal" on YCB-76 (at most 1.4 points: 43.6 against 45.0 at 10%)
    and "becomes clear" on the extended test set (at least 1.8: 83.2 against 81.4 at 100%);
    the margin is their midpoint, 1.6 points."""
    ycb76, extended = paper_figures.TABLE_II_YCB76["rows"], paper_figures.TABLE_I["rows"]
    minimal = max(abs(a - b) for a, b in zip(ycb76["L2G+DeCo"][1], ycb76["L2G"][1], strict=True))
    clear = min(a - b for a, b in zip(extended["L2G+DeCo"][1], extended["L2G"][1], strict=True))
    return minimal / 100.0, clear / 100.0, (minimal + clear) / 200.0


MARGIN = round(paper_scale_margin()[2], 6)  # 0.016: "the same" within 1.6 points


@dataclass(frozen=True)
class Rule:
    """A row holds when its true value lies in (lo, hi)."""

    lo: float
    hi: float

    @classmethod
    def of(cls, kind: str, margin: float = MARGIN) -> Rule:
        """The bounds of a row of `kind` (KINDS)."""
        if kind not in KINDS:
            raise ValueError(f"a row's kind must be one of {KINDS}, not {kind!r}")
        return {
            "greater": cls(0.0, math.inf),
            "same": cls(-margin, margin),
            "at_least": cls(-margin, math.inf),
            "at_most": cls(-math.inf, margin),
        }[kind]


def _t_sf(x: Any, df: float) -> Any:
    """P(T >= x) for a t with df degrees of freedom (elementwise on arrays)."""
    from scipy.special import ndtr, stdtr

    return ndtr(-np.asarray(x)) if df > 1e6 else stdtr(df, -np.asarray(x))


def _p_beyond(est: Estimate, end: float, sign: float) -> Any:
    """One-sided p of "the true value exceeds `end`" (sign +1) or "lies below it" (-1); 1
    without a test (df < 1); 0 or 1 where the spread is 0. Elementwise where the estimate
    and se are arrays (the simulations of tests/test_claim_rule.py)."""
    estimate, se = np.asarray(est.estimate, float), np.asarray(est.se, float)
    if est.df < 1:
        return np.ones_like(estimate) if estimate.ndim else 1.0
    distance = sign * (estimate - end)
    with np.errstate(divide="ignore", invalid="ignore"):
        p = np.where(se > 0, _t_sf(distance / np.where(se > 0, se, 1.0), est.df),
                     np.where(distance > 0, 0.0, 1.0))  # fmt: skip
    return p if p.ndim else float(p)


def p_values(est: Estimate | None, rule: Rule) -> tuple[Any, Any]:
    """(p_hold, p_fail) of a row (1, 1 without an estimate): p_hold the larger p of the
    tests that the value lies inside each finite end, p_fail the smaller p of the tests that
    it lies beyond one, times the number of finite ends (Bonferroni over the two of 'same')."""
    if est is None:
        return 1.0, 1.0
    inside, beyond = [], []
    if math.isfinite(rule.lo):
        inside.append(_p_beyond(est, rule.lo, 1.0))
        beyond.append(_p_beyond(est, rule.lo, -1.0))
    if math.isfinite(rule.hi):
        inside.append(_p_beyond(est, rule.hi, -1.0))
        beyond.append(_p_beyond(est, rule.hi, 1.0))
    p_hold = np.maximum.reduce(inside) if len(inside) > 1 else inside[0]
    p_fail = np.minimum(1.0, len(beyond) * np.minimum.reduce(beyond))
    return (float(p_hold) if np.ndim(p_hold) == 0 else p_hold,
            float(p_fail) if np.ndim(p_fail) == 0 else p_fail)  # fmt: skip


def interval(est: Estimate, level: float = LEVEL) -> tuple[float, float]:
    """estimate +- t_((1 + level) / 2, df) x se (the estimate alone without a test)."""
    if est.df < 1:
        return est.estimate, est.estimate
    half = t_quantile(0.5 + level / 2.0, est.df) * est.se
    return est.estimate - half, est.estimate + half


def holm(p: Sequence[float], alpha: float = ALPHA) -> list[bool]:
    """Holm's step-down rejections at family-wise level alpha."""
    order = sorted(range(len(p)), key=lambda i: p[i])
    out = [False] * len(p)
    for rank, i in enumerate(order):
        if p[i] > alpha / (len(p) - rank):
            break
        out[i] = True
    return out


def holm_adjusted(p: Sequence[float]) -> list[float]:
    """Holm-adjusted p values: a row fails when its adjusted p_fail is at most ALPHA."""
    order = sorted(range(len(p)), key=lambda i: p[i])
    out, running = [1.0] * len(p), 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(p) - rank) * p[i]))
        out[i] = running
    return out


def combine(
    p_hold: Sequence[float], p_fail: Sequence[float], alpha: float = ALPHA
) -> tuple[str, list[str]]:
    """(the claim's verdict, each row's) from its rows' p values: a row holds at p_hold <=
    alpha, fails when Holm over the rows rejects it; the claim holds when every row holds,
    does not hold when one fails, and is inconclusive otherwise."""
    failed = holm(p_fail, alpha)
    rows = [FAILS if f else HOLDS if ph <= alpha else INCONCLUSIVE
            for ph, f in zip(p_hold, failed, strict=True)]  # fmt: skip
    if rows and all(r == HOLDS for r in rows):
        return HOLDS, rows
    return (FAILS if FAILS in rows else INCONCLUSIVE), rows


# ---------------------------------------------------------------- what a claim reads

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
    claim at one setting, "M 50", "coverage" ...), terms(k) gives its terms at top-k%, and
    `kind` its row rule where it differs from the claim's (the M claim's decrease)."""

    label: str
    terms: Any  # Callable[[int | None], tuple[Term, ...]]
    kind: str | None = None


@dataclass(frozen=True)
class PaperClaim:
    """A claim of the paper's experiments section, checked at each k of `ks` (None: a row
    whose terms span the ks themselves) and each point.

    `text`: the claim as tested; `quote`: the paper's sentence it tests, verbatim from
    ../shared/paper/l2g-paper.tex; `kind`: the rows' rule (Rule.of); `paper_set`: the
    paper's test set the sentence is about (l2g.report.evidence.PAPER_TESTS), for the power
    of the paper's own test at the paper's own figures. terms(k) or over(metrics): the
    points, the latter read from the metrics (the values a study sweeps), raising
    LookupError when the study has no runs."""

    id: str
    text: str
    section: str
    terms: Any = None  # Callable[[int | None], tuple[Term, ...]]
    ks: tuple[int | None, ...] = (10, 30, 50, 100)
    kind: str = "greater"
    over: Any = None  # Callable[[Sequence[Mapping[str, Any]]], list[Point]]
    quote: str = ""
    paper_set: str = "extended"

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"claim {self.id}: kind must be one of {KINDS}")
        if (self.terms is None) == (self.over is None):
            raise ValueError(f"claim {self.id}: give either terms or over")

    def points(self, metrics: Sequence[Mapping[str, Any]]) -> list[Point]:
        """The settings the claim is checked at, given the metrics."""
        return self.over(metrics) if self.over is not None else [Point("", self.terms)]


def per_object(
    metrics: Sequence[Mapping[str, Any]], metric: str, k: int | None = None, zero: bool = True
) -> tuple[list[str], np.ndarray]:
    """(objects, values (S, O)) from the metrics JSONs of one model's S seeds on one test
    set: `metric` ("sim_success", "coverage" ...) at top-k% `k`, a view without a grasp
    counted as zero (`zero`; the authors' variant, views without a grasp left out,
    otherwise), or "random_candidate"; NaN where an object has no value."""
    if not metrics:
        raise ValueError("per_object: no metrics")
    objects = sorted(metrics[0]["objects"])
    values = np.full((len(metrics), len(objects)), np.nan)
    for s, m in enumerate(metrics):
        if sorted(m["objects"]) != objects:
            raise ValueError(f"per_object: seed {m.get('seed')} has other test objects")
        for o, obj in enumerate(objects):
            entry = m["objects"][obj]
            if metric == "random_candidate":
                value = entry[metric]["success"]
            elif zero:
                if "counted_as_zero" not in entry:
                    raise ValueError(f"per_object: {m.get('run', '?')} has no counted_as_zero")
                value = entry["counted_as_zero"][metric][str(k)]
            else:
                value = entry[metric][str(k)]
            values[s, o] = np.nan if value is None else value
    return objects, values


def per_view(metrics: Sequence[Mapping[str, Any]], metric: str, k: int) -> np.ndarray | None:
    """(S, O, V) per-view values counted as zero (evaluate's "per_view"), NaN where an
    object has fewer views or a view is not scored; None where a file has none, or the
    views differ between seeds."""
    objects = sorted(metrics[0]["objects"])
    entries = [[m["objects"][o] for o in objects] for m in metrics]
    if any("per_view" not in e for row in entries for e in row):
        return None
    ids = [[tuple(e["view_ids"]) for e in row] for row in entries]
    if any(i != ids[0] for i in ids):
        return None
    width = max(len(i) for i in ids[0])
    out = np.full((len(metrics), len(objects), width), np.nan)
    for s, row in enumerate(entries):
        for o, e in enumerate(row):
            vals = [np.nan if v is None else v for v in e["per_view"][metric][str(k)]]
            out[s, o, : len(vals)] = vals
    return out


@dataclass(frozen=True)
class TermData:
    """What a term reads from the metrics: objects, values (S, O) counted as zero, the
    authors' variant, per-view values (or None), the per-object entries (design fields) and
    the view ids."""

    objects: list[str]
    zero: np.ndarray
    left_out: np.ndarray
    views: np.ndarray | None
    entries: dict[str, Any]
    view_ids: tuple


def term_values(metrics: Sequence[Mapping[str, Any]], term: Term) -> TermData:
    """One term's values from every metrics JSON it matches (its seeds)."""
    runs = sorted((m for m in metrics if term.runs.matches(m)), key=lambda m: m.get("seed", 0))
    if not runs:
        raise LookupError(f"no runs of {term.runs} in the metrics")
    objects, zero = per_object(runs, term.metric, term.k)
    _, left_out = per_object(runs, term.metric, term.k, zero=False)
    entries = runs[0]["objects"]
    ids = tuple(tuple(entries[o].get("view_ids", ())) for o in objects)
    return TermData(objects, zero, left_out, per_view(runs, term.metric, term.k), entries, ids)


def _not_measured(claim: PaperClaim, reason: str) -> dict[str, Any]:
    return {"id": claim.id, "claim": claim.text, "quote": claim.quote, "section": claim.section,
            "kind": claim.kind, "verdict": NOT_MEASURED, "reason": reason, "per_k": []}  # fmt: skip


def _views(terms: Sequence[Term], datas: Sequence[TermData], keep: np.ndarray) -> np.ndarray | None:
    """The row's per-view differences (O, V), None without per-view values in every term or
    with other views in one."""
    if any(d.views is None or d.view_ids != datas[0].view_ids for d in datas):
        return None
    # the seeds share their views (view_ids): a view padded or not scored is NaN in each
    return sum(t.coef * d.views[:, keep].mean(axis=0) for t, d in zip(terms, datas, strict=True))


def row_figures(
    test_set: str,
    terms: Sequence[Term],
    datas: Sequence[TermData],
    rule: Rule,
    paper_set: str,
    n_boot: int = N_BOOT,
    seed: int = 0,
) -> dict[str, Any]:
    """One row of a claim: the estimate counted as zero, its standard error, interval and p
    values under `rule`, the authors' left-out variant, the units, the detectable
    difference, the variance components and the paper's own test's power at the paper's
    effect (`paper_set`)."""
    objects = datas[0].objects
    if any(d.objects != objects for d in datas):
        raise ValueError(f"{test_set}: the terms of a row cover other test objects")
    keep = np.logical_and.reduce([np.isfinite(d.zero).all(0) for d in datas])
    left = np.logical_and.reduce([np.isfinite(d.left_out).all(0) for d in datas])
    row: dict[str, Any] = {"lo": rule.lo, "hi": rule.hi, "objects": int(keep.sum()),
                           "left_out": None, "left_out_objects": int(left.sum())}  # fmt: skip
    if left.any():
        row["left_out"] = float(sum(t.coef * d.left_out[:, left].mean(0)
                                    for t, d in zip(terms, datas, strict=True)).mean())  # fmt: skip
    if not keep.any():  # no object scored in every run (coverage without annotations)
        return {**row, "estimate": None, "low": None, "high": None, "p_hold": 1.0,
                "p_fail": 1.0}  # fmt: skip
    design = design_of(test_set, objects, datas[0].entries).subset(keep)
    parts = [(t.coef, t.runs, d.zero[:, keep]) for t, d in zip(terms, datas, strict=True)]
    est = bootstrap(parts, design, n_boot, seed)
    low, high = interval(est)
    p_hold, p_fail = p_values(est, rule)
    means = sum(t.coef * d.zero[:, keep].mean(0) for t, d in zip(terms, datas, strict=True))
    comps = components(_views(terms, datas, keep), means, design.strata, design.clusters)
    row.update(estimate=est.estimate, se=est.se, df=est.df, low=low, high=high, p_hold=p_hold,
               p_fail=p_fail, units=design.describe(), detectable=detectable(est.se, est.df),
               components=comps)  # fmt: skip
    row["paper"] = paper_power(terms, rule, comps, paper_set)
    return row


def paper_power(
    terms: Sequence[Term], rule: Rule, comps: Components, paper_set: str
) -> dict[str, Any] | None:
    """The paper's own effect for these terms (None where the paper gives no figure for
    one), the standard error of the paper's test set from this row's variance components,
    and the power with which that test decides the paper's effect."""
    values = [paper_figures.paper_value(t.runs, t.metric, t.k, paper_set) for t in terms]
    if any(v is None for v in values):
        return None
    effect = sum(t.coef * v for t, v in zip(terms, values, strict=True)) / 100.0
    test = PAPER_TESTS[paper_set]
    se = comps.se(test.meshes, test.objects, test.views)
    chance = power(effect, rule.lo, rule.hi, se, test.meshes - 1)
    return {"effect": effect, "test": paper_set, "se": se, "power": chance,
            "lower_bound": comps.bound, "inside": bool(rule.lo < effect < rule.hi)}  # fmt: skip


def projection(row: Mapping[str, Any], rule: Rule, rows: int) -> dict[str, float] | None:
    """'To decide' of an inconclusive row: the test objects (objects_to_decide) at which an
    effect of the estimate's size would be decided with probability POWER, toward "holds"
    (one-sided ALPHA) where the estimate lies inside the rule's bounds, toward "does not
    hold" (ALPHA / (rows x ends), Holm's first step) beyond them; with its range over the
    95% interval (inf where the interval reaches a bound: the effect may be on it)."""
    if row.get("estimate") is None or row.get("se", 0) <= 0:
        return None
    finite = [e for e in (rule.lo, rule.hi) if math.isfinite(e)]

    def needed(theta: float) -> float:
        if rule.lo < theta < rule.hi:
            return objects_to_decide(min(abs(theta - e) for e in finite), row["se"], row["objects"])
        beyond = max(rule.lo - theta, theta - rule.hi)
        return objects_to_decide(beyond, row["se"], row["objects"], ALPHA / (rows * len(finite)))

    grid = np.linspace(row["low"], row["high"], 201)
    span = [needed(float(x)) for x in grid]
    crosses = any(row["low"] <= e <= row["high"] for e in finite)
    return {"point": needed(row["estimate"]), "least": min(span),
            "most": math.inf if crosses else max(span)}  # fmt: skip


def check_paper_claim(
    claim: PaperClaim, metrics: Sequence[Mapping[str, Any]], n_boot: int = N_BOOT, seed: int = 0
) -> dict[str, Any]:
    """The claims table's row of one claim: per point and k ("at": the point's label) the
    figures of `row_figures` and the verdict there, the claim's verdict (`combine`) and,
    for an inconclusive row, its projection; "not measured" (with the reason) when the claim
    has no point or a term has no runs."""
    try:
        points = claim.points(metrics)
    except LookupError as err:
        return _not_measured(claim, str(err))
    rows = []
    for point in points:
        kind = point.kind or claim.kind
        for k in claim.ks:
            terms, datas, missing = point.terms(k), [], []
            for term in terms:
                try:
                    datas.append(term_values(metrics, term))
                except LookupError as err:
                    missing.append(str(err))
            if missing:
                return _not_measured(claim, "; ".join(dict.fromkeys(missing)))
            test_set = terms[0].runs.test_set
            figures = row_figures(test_set, terms, datas, Rule.of(kind), claim.paper_set,
                                  n_boot, seed)  # fmt: skip
            rows.append({"at": point.label, "k": k, "kind": kind, **figures})
    verdict, each = combine([r["p_hold"] for r in rows], [r["p_fail"] for r in rows])
    adjusted = holm_adjusted([r["p_fail"] for r in rows])
    for r, v, a in zip(rows, each, adjusted, strict=True):
        r["verdict"], r["p_fail_holm"] = v, a
        if v == INCONCLUSIVE:
            r["to_decide"] = projection(r, Rule(r["lo"], r["hi"]), len(rows))
    return {"id": claim.id, "claim": claim.text, "quote": claim.quote, "section": claim.section,
            "kind": claim.kind, "paper_set": claim.paper_set, "verdict": verdict,
            "per_k": rows}  # fmt: skip
