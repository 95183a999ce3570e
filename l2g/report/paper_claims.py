"""The paper's claims, each with the sentence of the paper it tests (verbatim from
../shared/paper/l2g-paper.tex), the runs it compares and its rule (l2g.report.claims: the
statistics and the verdict rule): Table I, the Fig. 4 studies, the time complexity, the
generalization on YCB; the results this suite cannot reproduce, with the reason. claims.md
is written by l2g.report.claims_md."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from l2g.report.claims import (
    INCONCLUSIVE,
    NOT_MEASURED,
    SWEPT,
    PaperClaim,
    Point,
    Rule,
    Runs,
    Term,
    check_paper_claim,
    combine,
    interval,
    p_values,
    projection,
    study_of,
    sweep_defaults,
    swept_values,
)
from l2g.report.evidence import Components, detectable, power
from l2g.report.resampling import N_BOOT, bootstrap, free

KS = (10, 30, 50, 100)


def _beats(a: Runs, b: Runs, metric: str = "sim_success") -> Any:
    return lambda k: (Term(1.0, a, metric, k), Term(-1.0, b, metric, k))


def _mean_over_k(a: Runs, b: Runs) -> Any:
    """a - b averaged over the four k: one row for "in most of the settings"."""
    return lambda _: tuple(Term(c / len(KS), r, k=k) for c, r in ((1.0, a), (-1.0, b))
                           for k in KS)  # fmt: skip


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
L2G_REF = Runs("l2g", study="reference")  # the ablation's reference: L2G at the study budget


def _on(r: Runs, test_set: str = PROC, **kw: Any) -> Runs:
    return replace(r, test_set=test_set, **kw)


def _ablation(variant: str) -> Runs:
    return Runs("l2g", variant=variant, study="ablation")


def _fixed(*points: Point) -> Any:
    return lambda _metrics: list(points)


def _sweep(model: str, key: str, baseline: Runs | None = None) -> Any:
    """`over` of a claim across the robustness study's values of `key` ("m" or "nn") for
    `model`, read from the metrics: each swept run against the model's reference run
    (baseline None), or the reference and each swept run against `baseline`."""

    def points(metrics: Sequence[Mapping[str, Any]]) -> list[Point]:
        defaults = sweep_defaults(metrics, model)
        ref, name = Runs(model, study="reference"), SWEPT[key]
        out = []
        if baseline is not None:
            out.append(Point(f"{name} {defaults[key]} (reference)", _beats(ref, baseline)))
        for value in swept_values(metrics, model, key):
            runs = Runs(model, study="robustness", **{**defaults, key: value})
            out.append(Point(f"{name} {value}", _beats(runs, baseline or ref)))
        return out

    return points


def _m_shape(model: str) -> Any:
    """`over` of "a mild dependence on M, with a decrease in success rate for very high
    values": the same success as the reference at each swept M but the highest ('same'
    rows), and a lower one at the highest swept M, which must lie above the default (a
    'greater' row of reference - highest)."""

    def points(metrics: Sequence[Mapping[str, Any]]) -> list[Point]:
        defaults = sweep_defaults(metrics, model)
        values, ref = swept_values(metrics, model, "m"), Runs(model, study="reference")
        if max(values) < defaults["m"]:
            raise LookupError(f"no swept M of {model} above its default {defaults['m']}: the "
                              "decrease at very high M is not measured")  # fmt: skip
        out = []
        for value in values:
            runs = Runs(model, study="robustness", **{**defaults, "m": value})
            if value == max(values):
                out.append(Point(f"M {value} (highest: below the reference)", _beats(ref, runs),
                                 kind="greater"))  # fmt: skip
            else:
                out.append(Point(f"M {value}", _beats(runs, ref), kind="same"))
        return out

    return points


def _fractions(a: Runs, b: Runs) -> Any:
    """`over` of a claim across the training fractions: a's and b's fractions-study runs at
    each fraction present in the metrics, then their main runs at fraction 1."""

    def points(metrics: Sequence[Mapping[str, Any]]) -> list[Point]:
        studied = sorted({float(m.get("fraction", 1.0)) for m in metrics
                          if study_of(m) == "fractions" and m.get("test_set") == a.test_set
                          and m.get("model") in (a.model, b.model)})  # fmt: skip
        if not studied:
            raise LookupError(f"no fractions-study runs of {a.model} or {b.model}")
        at = [(f, replace(a, study="fractions", fraction=f), replace(b, study="fractions",
               fraction=f)) for f in studied]  # fmt: skip
        return [Point(f"fraction {f:g}", _beats(ra, rb)) for f, ra, rb in at] + [
            Point("fraction 1 (main runs)", _beats(a, b))
        ]

    return points


def _at(model: str, fraction: float) -> Runs:
    return Runs(model, study="fractions", fraction=fraction)


STUDY_BUDGET = ("a conservative comparison: the sweep at the study budget, studies.steps, "
                "{0}'s main run at the full train.steps")  # fmt: skip
Q = {  # the paper's sentences, verbatim (LaTeX kept; `plain` prints them)
    "outperform": r"The results reported in Table~\ref{tab:sota} (left) show that L2G and "
    r"L2G+DeCo consistently outperform the corresponding GPNet and GPNet+DeCo baselines.",
    "deco_clear": r"Instead, the advantage of DeCo becomes clear for both GPNet and L2G when "
    r"focusing on the simulation-based results of the extended test set which should be "
    r"considered the more reliable testbed.",
    "drop": r"Notably, by increasing @k\%, \ie when taking into account predictions with lower "
    r"confidence, the performances of the baselines drop significantly, whereas L2G maintains "
    r"high success rates.",
    "coverage": r"By combining this information with the increased coverage rate we can "
    r"conclude that L2G is effectively providing a wide variety of reliable grasp predictions "
    r"and that DeCo further enhances this effect.",
    "no_proj": r"L2G w/o proj performs worse than L2G when considering the top 10, 30 and 50\% "
    r"grasps, while on the entire set (100\%) the results are the same.",
    "fps": r"The success rate of FPS is always lower than L2G",
    "no_sample": r"we report it as a reference to show how our efficient L2G approaches its "
    r"results and becomes equal or better when considering the top 50\% predicted grasps and "
    r"the entire set.",
    "m": r"the performance of L2G has a mild dependence on $M$, with a decrease in success "
    r"rate for very high values",
    "nn": r"while it is more robust to the choice of $nn$.",
    "trend": r"The trend is similar also when using the DeCo encoder.",
    "advantage": r"Both L2G and L2G+DeCo maintain their advantages over the GPNet baseline.",
    "low_shot": r"show that L2G outperforms GPNet even in low-shot scenarios.",
    "quarter": r"By comparing the accuracy of L2G at 0.25 (89.7) with that of GPNet at 1 (87.0) "
    r"the low sample complexity of L2G appears even more evident.",
    "half": r"Similar conclusions can be drawn also comparing L2G+DeCo at 0.5 (91.7) with "
    r"GPNet+DeCo at 1 (91.2).",
    "quantization": r"DeCo well combines with the handcrafted space quantization strategy of "
    r"GPNet at 0.25 producing the best results.",
    "time": r"allows to compare GPNet and L2G in terms of minimum and maximum inference time, "
    r"showing the significant advantage of our approach.",
    "ycb8": r"On YCB-8, L2G outperforms the GPNet baseline by a large margin in terms of both "
    r"success rates and coverage.",
    "ycb8_deco": r"L2G+DeCo shows a further advantage over L2G which is particularly evident on "
    r"the simulation based results.",
    "ycb8_gpnet_deco": r"Interestingly, the DeCo encoder provides a significant improvement "
    r"also to GPNet, with GPNet+DeCo reaching similar or even better success rate in "
    r"simulation than L2G.",
    "ycb8_most": r"Still, the results of GPNet+DeCo remain lower than L2G+DeCo in most of the "
    r"settings.",
    "ycb76_top": r"On the large YCB-76, L2G shows top simulation-based results, demonstrating "
    r"its generalization abilities.",
    "ycb76_minimal": r"In this case the advantage obtained by using DeCo appears minimal over "
    r"the already high success rate of L2G.",
    "ycb76_gpnet_deco": r"On the other hand, the results of GPNet+DeCo are significantly higher "
    r"than those of GPNet, despite remaining lower than L2G.",
    "weaker": r"These findings suggest that the choice of the feature encoder is important for "
    r"improving generalization on weaker models.",
}


def plain(quote: str) -> str:
    """A quote's LaTeX as text: Table I, %, i.e., M ..."""
    for tex, text in ((r"Table~\ref{tab:sota}", "Table I"), (r"\%", "%"), (r"\ie", "i.e."),
                      ("$", ""), ("~", " ")):  # fmt: skip
        quote = quote.replace(tex, text)
    return quote


def _claim(id: str, text: str, section: str, quote: str, **kw: Any) -> PaperClaim:
    return PaperClaim(id, text, section, quote=Q[quote], **kw)


SIM_COV = ("simulation success", "coverage")
PAPER_CLAIMS: tuple[PaperClaim, ...] = (
    _claim("l2g>gpnet", "L2G beats GPNet at every k (simulation success)", "Table I",
           "outperform", terms=_beats(L2G, GPNET)),
    _claim("l2g_deco>gpnet_deco", "L2G+DeCo beats GPNet+DeCo at every k", "Table I",
           "outperform", terms=_beats(L2G_DECO, GPNET_DECO)),
    _claim("deco_helps_l2g", "DeCo improves L2G's simulation success at every k (extended "
           "test set)", "Table I", "deco_clear", terms=_beats(L2G_DECO, L2G)),
    _claim("deco_helps_gpnet", "DeCo improves GPNet's simulation success at every k",
           "Table I", "deco_clear", terms=_beats(GPNET_DECO, GPNET)),
    _claim("l2g_keeps_success", "as k grows GPNet's success drops more than L2G's (from the "
           "top 10% to the top k%)", "Table I", "drop", terms=_drop_minus_drop(L2G, GPNET),
           ks=(30, 50, 100)),
    _claim("l2g_coverage>gpnet", "L2G covers more of the positive grasps than GPNet at every "
           "k", "Table I", "coverage", terms=_beats(L2G, GPNET, "coverage")),
    _claim("no_proj<l2g", "L2G w/o proj is below L2G at the top 10, 30 and 50% (both at the "
           "study budget)", "Sampling ablation", "no_proj",
           terms=_beats(L2G_REF, _ablation("no_proj")), ks=(10, 30, 50)),
    _claim("no_proj=l2g@100", "L2G w/o proj equals L2G on all grasps (100%, within the "
           "margin; both at the study budget)", "Sampling ablation", "no_proj",
           terms=_beats(L2G_REF, _ablation("no_proj")), ks=(100,), kind="same"),
    _claim("fps<l2g", "FPS in place of the learned sampler is below L2G at every k (both at "
           "the study budget)", "Sampling ablation", "fps",
           terms=_beats(L2G_REF, _ablation("fps"))),
    _claim("l2g>=no_sample", "L2G is equal to or better than no-sample at the top 50% and "
           "100% (non-inferior within the margin; both at the study budget)",
           "Sampling ablation", "no_sample", terms=_beats(L2G_REF, _ablation("no_sample")),
           ks=(50, 100), kind="at_least"),
    _claim("l2g@M", "L2G has a mild dependence on M: the same success as at the default M "
           "(the reference run, both at the study budget) at every swept M but the highest, "
           "and a lower one at the highest", "Robustness", "m", kind="same",
           over=_m_shape("l2g")),
    _claim("l2g@nn=l2g", "L2G is robust to nn: at every swept nn the same success as at the "
           "default nn (the reference run, both at the study budget)", "Robustness", "nn",
           kind="same", over=_sweep("l2g", "nn")),
    _claim("l2g_deco@M", "the trend is similar with the DeCo encoder: L2G+DeCo's success the "
           "same as at the default M at every swept M but the highest, lower at the highest",
           "Robustness", "trend", kind="same", over=_m_shape("l2g_deco")),
    _claim("l2g_deco@nn=l2g_deco", "the trend is similar with the DeCo encoder: at every "
           "swept nn L2G+DeCo's success the same as at the default nn", "Robustness",
           "trend", kind="same", over=_sweep("l2g_deco", "nn")),
    _claim("l2g@M>gpnet", "L2G keeps its advantage over GPNet at every M of the sweep ("
           + STUDY_BUDGET.format("GPNet") + ")", "Robustness", "advantage",
           over=_sweep("l2g", "m", GPNET)),
    _claim("l2g@nn>gpnet", "L2G keeps its advantage over GPNet at every nn of the sweep ("
           + STUDY_BUDGET.format("GPNet") + ")", "Robustness", "advantage",
           over=_sweep("l2g", "nn", GPNET)),
    _claim("l2g_deco@M>gpnet_deco", "L2G+DeCo keeps its advantage over GPNet+DeCo at every M "
           "of the sweep (" + STUDY_BUDGET.format("GPNet+DeCo") + ")", "Robustness",
           "advantage", over=_sweep("l2g_deco", "m", GPNET_DECO)),
    _claim("l2g_deco@nn>gpnet_deco", "L2G+DeCo keeps its advantage over GPNet+DeCo at every "
           "nn of the sweep (" + STUDY_BUDGET.format("GPNet+DeCo") + ")", "Robustness",
           "advantage", over=_sweep("l2g_deco", "nn", GPNET_DECO)),
    _claim("l2g@fraction>gpnet@fraction", "L2G outperforms GPNet at every training fraction "
           "(success @10, the fourth plot's; the fractions study's runs, each trained for its "
           "fraction of the main runs' steps with the study budget as a floor, and 1: the "
           "main runs)", "Sample complexity", "low_shot", over=_fractions(L2G, GPNET),
           ks=(10,)),
    _claim("l2g@0.25>gpnet@1", "L2G trained on 0.25 of the data beats GPNet on all of it "
           "(success @10)", "Sample complexity", "quarter",
           terms=_beats(_at("l2g", 0.25), GPNET), ks=(10,)),
    _claim("l2g_deco@0.5>gpnet_deco@1", "L2G+DeCo on 0.5 of the data beats GPNet+DeCo on all "
           "of it (success @10)", "Sample complexity", "half",
           terms=_beats(_at("l2g_deco", 0.5), GPNET_DECO), ks=(10,)),
    _claim("gpnet_deco@0.25_best", "GPNet+DeCo on 0.25 of the data beats every other model "
           "on 0.25 (success @10)", "Sample complexity", "quantization", ks=(10,),
           over=_fixed(*(Point(f"against {name}", _beats(_at("gpnet_deco", 0.25), _at(m, 0.25)))
                         for m, name in (("l2g", "L2G"), ("l2g_deco", "L2G+DeCo"),
                                         ("gpnet", "GPNet"))))),
    _claim("l2g>gpnet_unseen", "L2G beats GPNet on the unseen set at every k, in simulation "
           "success and in coverage ('by a large margin' is not quantified: tested as above "
           "0)", "Generalization (YCB-8)", "ycb8", paper_set="YCB-8",
           over=_fixed(*(Point(name, _beats(_on(L2G, EXT), _on(GPNET, EXT), metric))
                         for metric, name in zip(("sim_success", "coverage"), SIM_COV,
                                                 strict=True)))),
    _claim("deco_helps_l2g_unseen", "DeCo improves L2G's simulation success on the unseen set "
           "at every k", "Generalization (YCB-8)", "ycb8_deco", paper_set="YCB-8",
           terms=_beats(_on(L2G_DECO, EXT), _on(L2G, EXT))),
    _claim("deco_helps_gpnet_unseen", "DeCo improves GPNet's simulation success on the unseen "
           "set at every k", "Generalization (YCB-8)", "ycb8_gpnet_deco", paper_set="YCB-8",
           terms=_beats(_on(GPNET_DECO, EXT), _on(GPNET, EXT))),
    _claim("gpnet_deco>=l2g_unseen", "GPNet+DeCo is similar to or better than L2G on the "
           "unseen set at every k (non-inferior within the margin)", "Generalization (YCB-8)",
           "ycb8_gpnet_deco", paper_set="YCB-8", kind="at_least",
           terms=_beats(_on(GPNET_DECO, EXT), _on(L2G, EXT))),
    _claim("l2g_deco>gpnet_deco_unseen", "L2G+DeCo beats GPNet+DeCo on the unseen set on "
           "average over the four k ('in most of the settings')", "Generalization (YCB-8)",
           "ycb8_most", paper_set="YCB-8", ks=(None,),
           terms=_mean_over_k(_on(L2G_DECO, EXT), _on(GPNET_DECO, EXT))),
    _claim("l2g_top_unseen", "L2G is the top model on the unseen set: above GPNet, "
           "GPNet+DeCo and L2G+DeCo at every k", "Generalization (YCB-76)", "ycb76_top",
           paper_set="YCB-76",
           over=_fixed(*(Point(f"against {name}", _beats(_on(L2G, EXT), _on(r, EXT)))
                         for r, name in ((GPNET, "GPNet"), (GPNET_DECO, "GPNet+DeCo"),
                                         (L2G_DECO, "L2G+DeCo"))))),
    _claim("deco_minimal_l2g_unseen", "DeCo's gain on L2G on the unseen set is at most minimal "
           "at every k (below the margin)", "Generalization (YCB-76)", "ycb76_minimal",
           paper_set="YCB-76", kind="at_most", terms=_beats(_on(L2G_DECO, EXT), _on(L2G, EXT))),
    _claim("gpnet_deco_between_unseen", "on the unseen set GPNet+DeCo is above GPNet and below "
           "L2G at every k", "Generalization (YCB-76)", "ycb76_gpnet_deco", paper_set="YCB-76",
           over=_fixed(Point("above GPNet", _beats(_on(GPNET_DECO, EXT), _on(GPNET, EXT))),
                       Point("below L2G", _beats(_on(L2G, EXT), _on(GPNET_DECO, EXT))))),
    _claim("deco_helps_gpnet_more_unseen", "on the unseen set DeCo helps GPNet more than L2G",
           "Generalization (YCB-76)", "weaker", paper_set="YCB-76",
           terms=_gain_minus_gain(_on(GPNET_DECO, EXT), _on(GPNET, EXT), _on(L2G_DECO, EXT),
                                  _on(L2G, EXT))),
)  # fmt: skip

NOT_REPRODUCED = (
    ("Table I, single-view test set", "the ShapeNetSem-8 test set of GPNet's paper (one fixed "
     "view per object) belongs to their data; the suite's procedural test set has only its "
     "extended form (every view a test sample)"),
    ("Table I, GraspNet row", "GraspNet (a VAE grasp sampler with a refinement network) is "
     "not part of this suite"),
    ("Table II (right), YCB-76", "YCB meshes cannot be downloaded here; the external set of "
     "pybullet_data meshes stands in for YCB-8 and YCB-76 (Table II of reports/tables.md)"),
    ("Table III, robot trials", "the suite has no robot; its trials are the simulated ones"),
)  # fmt: skip


@dataclass(frozen=True)
class TimingClaim:
    """`fast` is faster than `slow`: the mean over the timing study's clouds of
    log10(slow's time / fast's time), paired by cloud, above 0; the paper's effect is the
    smaller of its two ratios, at the minimum and at the maximum time per shape."""

    id: str
    text: str
    fast: str
    slow: str
    quote: str = ""


TIMING_CLAIMS = (
    TimingClaim("l2g_faster", "L2G is faster than GPNet per cloud (inference, raw cloud to "
                "grasps; log10 of the time ratio)", "l2g", "gpnet", Q["time"]),
)  # fmt: skip
TIMED_SHAPES = 150  # the paper does not say which shapes it timed: the extended test set's


def paper_timing_effect(fast: str, slow: str) -> float | None:
    """log10 of the paper's ratio of slow's to fast's time, the smaller of min and max."""
    from l2g.report.paper_figures import TIMING

    rows = {model: (low, high) for model, low, high in TIMING["rows"].values()}
    if fast not in rows or slow not in rows:
        return None
    return min(math.log10(s / f) for s, f in zip(rows[slow], rows[fast], strict=True))


def check_timing_claim(
    claim: TimingClaim, timing: Mapping[str, Any] | None, n_boot: int = N_BOOT, seed: int = 0
) -> dict[str, Any]:
    """The claims table's row of a timing claim from reports/timing.json (its per-cloud
    "ms" lists), clouds resampled freely."""
    row = {"id": claim.id, "claim": claim.text, "quote": claim.quote,
           "section": "Time complexity", "kind": "ratio", "paper_set": "timing"}  # fmt: skip
    models = (timing or {}).get("models", {})
    if claim.fast not in models or claim.slow not in models:
        return {**row, "verdict": NOT_MEASURED, "reason": "no timing of both models",
                "per_k": []}  # fmt: skip
    fast, slow = (np.log10(np.asarray(models[m]["ms"], float)) for m in (claim.fast, claim.slow))
    est = bootstrap([(1.0, "slow", slow[None]), (-1.0, "fast", fast[None])], free(len(fast)),
                    n_boot, seed)  # fmt: skip
    rule = Rule.of("greater")
    low, high = interval(est)
    p_hold, p_fail = p_values(est, rule)
    verdict, (each,) = combine([p_hold], [p_fail])
    ratios = [10 ** (s - f) for s, f in ((slow.min(), fast.min()), (slow.max(), fast.max()))]
    effect = paper_timing_effect(claim.fast, claim.slow)
    spread = Components(0.0, est.se**2 * len(fast), 0.0)
    paper = None
    if effect is not None:
        se = spread.se(TIMED_SHAPES, TIMED_SHAPES, 1)
        paper = {"effect": effect, "test": "timing", "se": se, "lower_bound": False,
                 "power": power(effect, rule.lo, rule.hi, se, TIMED_SHAPES - 1),
                 "inside": effect > 0}  # fmt: skip
    figures = {"at": f"per cloud (ratio of the minima {ratios[0]:.0f}x, of the maxima "
               f"{ratios[1]:.0f}x)", "k": None, "kind": "greater", "lo": rule.lo,
               "hi": rule.hi, "estimate": est.estimate, "se": est.se, "df": est.df,
               "low": low, "high": high, "p_hold": p_hold, "p_fail": p_fail,
               "p_fail_holm": p_fail, "objects": len(fast), "units": f"{len(fast)} clouds",
               "detectable": detectable(est.se, est.df), "left_out": None, "paper": paper,
               "verdict": each}  # fmt: skip
    if each == INCONCLUSIVE:
        figures["to_decide"] = projection(figures, rule, 1)
    return {**row, "verdict": verdict, "per_k": [figures]}


def all_claims(
    metrics: Sequence[Mapping[str, Any]], timing: Mapping[str, Any] | None, **kwargs: Any
) -> list[dict[str, Any]]:
    """The rows of every paper claim and timing claim."""
    rows = [check_paper_claim(c, metrics, **kwargs) for c in PAPER_CLAIMS]
    return rows + [check_timing_claim(c, timing, **kwargs) for c in TIMING_CLAIMS]
