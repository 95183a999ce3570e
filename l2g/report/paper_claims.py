"""The paper's claims, each with the runs it compares and its rule (l2g.report.claims: the
statistics and the verdict rule, fixed in advance): Tables I and II, the Fig. 4 studies, the
time complexity; the claims this suite cannot reproduce, with the reason; and claims.md."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from l2g.report.claims import (
    INCONCLUSIVE,
    MARGIN,
    POWER,
    SWEPT,
    PaperClaim,
    Point,
    Runs,
    Term,
    bootstrap,
    check_paper_claim,
    detectable,
    objects_to_decide,
    study_of,
    sweep_defaults,
    swept_values,
    verdict,
)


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
L2G_REF = Runs("l2g", study="reference")  # the ablation's reference: L2G at the study budget


def _on(r: Runs, test_set: str = PROC, **kw: Any) -> Runs:
    return replace(r, test_set=test_set, **kw)


def _ablation(variant: str) -> Runs:
    return Runs("l2g", variant=variant, study="ablation")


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


STUDY_BUDGET = ("a conservative comparison: the sweep at the study budget, studies.steps, "
                "{0}'s main run at the full train.steps")  # fmt: skip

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
    PaperClaim("fps<l2g", "FPS in place of the learned sampler is below L2G at every k (both "
               "at the study budget)", "Sampling ablation", _beats(L2G_REF, _ablation("fps"))),
    PaperClaim("no_proj<l2g", "L2G w/o proj is below L2G at the top 10, 30 and 50% (both at "
               "the study budget)", "Sampling ablation", _beats(L2G_REF, _ablation("no_proj")),
               ks=(10, 30, 50)),
    PaperClaim("no_proj=l2g@100", "L2G w/o proj equals L2G on all grasps (100%; both at the "
               "study budget)", "Sampling ablation", _beats(L2G_REF, _ablation("no_proj")),
               ks=(100,), kind="same"),
    PaperClaim("l2g>=no_sample", "L2G is equal to or better than no-sample at the top 50% "
               "and 100% (both at the study budget)", "Sampling ablation",
               _beats(L2G_REF, _ablation("no_sample")), ks=(50, 100)),
    PaperClaim("l2g@M=l2g", "L2G has a mild dependence on M: at every swept M its success is "
               "the same as at the default M (the reference run, both at the study budget; "
               "the paper sees a decrease for very high M)", "Robustness", kind="same",
               over=_sweep("l2g", "m")),
    PaperClaim("l2g@nn=l2g", "L2G is robust to nn: at every swept nn its success is the same "
               "as at the default nn (the reference run, both at the study budget)",
               "Robustness", kind="same", over=_sweep("l2g", "nn")),
    PaperClaim("l2g_deco@M=l2g_deco", "the trend is similar with the DeCo encoder: at every "
               "swept M L2G+DeCo's success is the same as at the default M (the reference "
               "run, both at the study budget)", "Robustness", kind="same",
               over=_sweep("l2g_deco", "m")),
    PaperClaim("l2g_deco@nn=l2g_deco", "the trend is similar with the DeCo encoder: at every "
               "swept nn L2G+DeCo's success is the same as at the default nn (the reference "
               "run, both at the study budget)", "Robustness", kind="same",
               over=_sweep("l2g_deco", "nn")),
    PaperClaim("l2g@M>gpnet", "L2G keeps its advantage over GPNet at every M of the sweep ("
               + STUDY_BUDGET.format("GPNet") + ")", "Robustness",
               over=_sweep("l2g", "m", GPNET)),
    PaperClaim("l2g@nn>gpnet", "L2G keeps its advantage over GPNet at every nn of the sweep ("
               + STUDY_BUDGET.format("GPNet") + ")", "Robustness",
               over=_sweep("l2g", "nn", GPNET)),
    PaperClaim("l2g_deco@M>gpnet_deco", "L2G+DeCo keeps its advantage over GPNet+DeCo at "
               "every M of the sweep (" + STUDY_BUDGET.format("GPNet+DeCo") + ")",
               "Robustness", over=_sweep("l2g_deco", "m", GPNET_DECO)),
    PaperClaim("l2g_deco@nn>gpnet_deco", "L2G+DeCo keeps its advantage over GPNet+DeCo at "
               "every nn of the sweep (" + STUDY_BUDGET.format("GPNet+DeCo") + ")",
               "Robustness", over=_sweep("l2g_deco", "nn", GPNET_DECO)),
    PaperClaim("l2g@fraction>gpnet@fraction", "L2G outperforms GPNet at every training "
               "fraction (the fractions study's, each trained for its fraction of the main "
               "runs' steps with the study budget as a floor, and 1: the "
               "main runs)", "Sample complexity", over=_fractions(L2G, GPNET)),
    PaperClaim("l2g@0.25>gpnet@1", "L2G trained on 0.25 of the data beats GPNet on all of "
               "it", "Sample complexity", _beats(_on(L2G, study="fractions", fraction=0.25),
                                                 GPNET)),
    PaperClaim("l2g_deco@0.5>gpnet_deco@1", "L2G+DeCo on 0.5 of the data beats GPNet+DeCo "
               "on all of it", "Sample complexity",
               _beats(_on(L2G_DECO, study="fractions", fraction=0.5), GPNET_DECO)),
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
                       "detectable": detectable(low, high), "objects": len(fast),
                       "to_decide": objects_to_decide(estimate, low, high, len(fast),
                                                      claim.threshold),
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
    "not hold when it fails at one, and is inconclusive otherwise; a claim over swept values "
    "(M, nn, training fraction: every value with runs in the metrics) is checked at every "
    "value and k and combined by the same rule. A timing claim compares "
    "log10 of the time ratio per cloud (the timing study's clouds) with its threshold by the "
    "'greater' rule. The rules and the claims were written before any run; nothing is "
    "tuned on the test sets. 'Detectable' is the power of each test at this test set's "
    f"size: the smallest true difference it would find with {100 * POWER:.0f}% probability, "
    "(1.96 + 0.84) x the standard error its own interval shows; an effect smaller than that "
    "is left inconclusive here, whether or not it is real (more test objects shrink it as "
    "1 / sqrt(objects)). 'To decide' projects that to the test objects (clouds, for a timing "
    "claim) at which an effect of the size measured would be decided with the same "
    "probability, objects x (detectable / distance to the verdict's bound)^2: for an "
    "inconclusive row, how much larger the test set would have to be; a projection from this "
    "test set's spread, not a promise."
)


def claims_markdown(
    rows: Sequence[Mapping[str, Any]], profile: str, commit: str, imported: bool = False
) -> str:
    """reports/claims.md: every claim's figures, interval and verdict, then the results this
    suite does not reproduce (imported: the unseen set is the released YCB-76, which then
    is not among them)."""
    lines = [
        "# The paper's claims, checked",
        "",
        f"Profile `{profile}`, commit `{commit}`. Written by the `report` stage from "
        "reports/metrics/*.json and reports/timing.json.",
        "",
        RULES,
        "",
        "| claim | section | setting, k | ours | 95% interval | detectable | objects "
        "| to decide | verdict there | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        if not row["per_k"]:
            lines.append(f"| {row['claim']} | {row['section']} | | | | | | | | {row['verdict']} "
                         f"({row.get('reason', '')}) |")  # fmt: skip
            continue
        scale, unit = (1.0, "") if row.get("kind") == "ratio" else (100.0, " pts")
        for i, r in enumerate(row["per_k"]):
            first = i == 0
            if r["estimate"] is None:
                ours, interval, power = "no object with grasps from every run", "", ""
            else:
                ours = f"{scale * r['estimate']:+.2f}{unit}"
                interval = f"[{scale * r['low']:+.2f}, {scale * r['high']:+.2f}]"
                power = f"{scale * r['detectable']:.2f}{unit}" if "detectable" in r else ""
            at = ", ".join(
                ([r["at"]] if r.get("at") else []) + ([f"{r['k']}%"] if r["k"] is not None else [])
            )
            lines.append(
                f"| {row['claim'] if first else ''} | {row['section'] if first else ''} | "
                f"{at} | {ours} | {interval} | {power} | {r.get('objects', '')} | "
                f"{_to_decide(r)} | {r['verdict']} | {row['verdict'] if first else ''} |"
            )
    lines += ["", "## Not reproduced", ""]
    lines += [
        f"- {what}: {why}." for what, why in NOT_REPRODUCED if not (imported and "YCB" in what)
    ]
    return "\n".join(lines) + "\n"


def _to_decide(r: Mapping[str, Any]) -> str:
    """The projected test size of an inconclusive row ("-" for a decided one, blank unknown)."""
    if r["verdict"] != INCONCLUSIVE:
        return "-"
    return "" if r.get("to_decide") is None else str(r["to_decide"])


def all_claims(
    metrics: Sequence[Mapping[str, Any]], timing: Mapping[str, Any] | None, **kwargs: Any
) -> list[dict[str, Any]]:
    """The rows of every paper claim and timing claim."""
    rows = [check_paper_claim(c, metrics, **kwargs) for c in PAPER_CLAIMS]
    return rows + [check_timing_claim(c, timing, **kwargs) for c in TIMING_CLAIMS]
