"""The claims evaluator on hand-made per-object metrics: a claim that holds, one that fails,
one within the spread; seeds; the timing ratio; reading per-object metrics; the study claims
(ablation against the reference run, the M / nn sweeps, the training fractions)."""

from __future__ import annotations

import numpy as np
import pytest

from l2g.report.claims import (
    FAILS,
    HOLDS,
    INCONCLUSIVE,
    Claim,
    bootstrap,
    check,
    per_object,
    verdict,
)

BEATS = Claim("beats", "A beats B at k = 10")


def test_a_claim_that_holds_and_one_that_fails() -> None:
    rng = np.random.default_rng(0)
    b = rng.uniform(0.2, 0.4, size=30)
    a = b + 0.2 + rng.normal(0, 0.02, size=30)  # clearly better on every object
    row = check(BEATS, a, b)
    assert row["verdict"] == HOLDS
    assert row["low"] > 0.15 and row["high"] < 0.25
    assert row["estimate"] == pytest.approx(float((a - b).mean()))
    assert check(BEATS, b, a)["verdict"] == FAILS


def test_a_difference_within_the_spread_is_inconclusive() -> None:
    rng = np.random.default_rng(1)
    b = rng.uniform(0.2, 0.6, size=12)
    a = b + rng.normal(0.01, 0.2, size=12)  # a hair better on average, noisy per object
    row = check(BEATS, a, b)
    assert row["low"] < 0 < row["high"]
    assert row["verdict"] == INCONCLUSIVE


def test_seeds_widen_the_interval() -> None:
    rng = np.random.default_rng(2)
    b = np.full(20, 0.3)
    base = rng.normal(0.1, 0.02, size=20)
    one_seed = (b + base)[None]
    spread = b + base + rng.normal(0, 0.1, size=(3, 20))  # three seeds that disagree
    _, lo1, hi1 = bootstrap(one_seed, b)
    _, lo3, hi3 = bootstrap(spread, b)
    assert hi3 - lo3 > hi1 - lo1


def test_log10_ratio_for_two_orders_of_magnitude() -> None:
    faster = Claim("time", "A is two orders of magnitude faster", "log10_ratio", 2.0)
    a = np.full(10, 0.01)  # seconds
    assert check(faster, a, np.full(10, 5.0))["verdict"] == HOLDS  # 500x
    assert check(faster, a, np.full(10, 0.2))["verdict"] == FAILS  # 20x
    with pytest.raises(ValueError):
        Claim("x", "y", "ratio")


def test_objects_without_values_are_left_out_and_rule_edges() -> None:
    a = np.array([0.9, np.nan, 0.8])
    b = np.array([0.1, 0.2, np.nan])
    estimate, low, high = bootstrap(a, b)
    assert estimate == low == high == pytest.approx(0.8)  # one object left
    with pytest.raises(ValueError):
        bootstrap(np.array([np.nan]), np.array([0.1]))
    assert verdict(0.1, 0.2, 0.0) == HOLDS
    assert verdict(-0.2, -0.1, 0.0) == FAILS
    assert verdict(0.0, 0.2, 0.0) == INCONCLUSIVE


def test_per_object_reads_the_metrics_files() -> None:
    def metrics(seed: int, value: float) -> dict:
        obj = {
            "sim_success": {"10": value, "100": None},
            "random_candidate": {"success": 0.4, "views": 5},
        }
        return {"seed": seed, "objects": {"b": obj, "a": dict(obj)}}

    objects, values = per_object([metrics(0, 0.5), metrics(1, 0.7)], "sim_success", 10)
    assert objects == ["a", "b"]
    np.testing.assert_allclose(values, [[0.5, 0.5], [0.7, 0.7]])
    _, none = per_object([metrics(0, 0.5)], "sim_success", 100)
    assert np.isnan(none).all()
    _, rand = per_object([metrics(0, 0.5)], "random_candidate")
    np.testing.assert_allclose(rand, 0.4)


def _metrics(
    model, test_set="synthetic-test", seed=0, values=None, variant="full", fraction=1.0, **study
):
    """A metrics JSON with per-object sim_success / coverage {k: value} from values[obj];
    `study`: the study fields (study, m, nn, steps) of a study run."""
    objects = {
        obj: {
            "sim_success": {str(k): v - 0.001 * k for k in (10, 30, 50, 100)},
            "coverage": {str(k): v / 2 for k in (10, 30, 50, 100)},
        }
        for obj, v in values.items()
    }
    return {"model": model, "test_set": test_set, "seed": seed, "variant": variant,
            "fraction": fraction, "objects": objects, **study}  # fmt: skip


def test_paper_claims_hold_fail_or_are_not_measured() -> None:
    from l2g.report.claims import check_paper_claim
    from l2g.report.paper_claims import PAPER_CLAIMS

    rng = np.random.default_rng(3)
    objs = [f"o{i}" for i in range(25)]
    base = dict(zip(objs, rng.uniform(0.3, 0.5, 25), strict=True))
    metrics = [
        _metrics("l2g", seed=s, values={o: v + 0.2 for o, v in base.items()}) for s in (0, 1)
    ] + [_metrics("gpnet", values=base)]
    claims = {c.id: c for c in PAPER_CLAIMS}
    row = check_paper_claim(claims["l2g>gpnet"], metrics)
    assert row["verdict"] == HOLDS and [r["k"] for r in row["per_k"]] == [10, 30, 50, 100]
    assert all(r["low"] > 0.15 for r in row["per_k"])
    swapped = [{**m, "model": {"l2g": "gpnet", "gpnet": "l2g"}[m["model"]]} for m in metrics]
    assert check_paper_claim(claims["l2g>gpnet"], swapped)["verdict"] == FAILS
    missing = check_paper_claim(claims["fps<l2g"], metrics)
    assert missing["verdict"] == "not measured" and "fps" in missing["reason"]


def test_same_and_drop_claims() -> None:
    from l2g.report.claims import check_paper_claim, combine, same_verdict
    from l2g.report.paper_claims import PAPER_CLAIMS

    claims = {c.id: c for c in PAPER_CLAIMS}
    rng = np.random.default_rng(4)
    objs = {f"o{i}": v for i, v in enumerate(rng.uniform(0.4, 0.6, 30))}
    noisy = {o: v + rng.normal(0, 0.01) for o, v in objs.items()}
    metrics = [
        _metrics("l2g", values=objs, study="reference"),
        _metrics("l2g", values=noisy, variant="no_proj", study="ablation"),
    ]
    assert check_paper_claim(claims["no_proj=l2g@100"], metrics)["verdict"] == HOLDS
    # both models lose 0.001 per k point from 10% to k%: the same drop, within the spread
    metrics += [_metrics("gpnet", values=noisy)]
    row = check_paper_claim(claims["l2g_keeps_success"], metrics)
    assert all(abs(r["estimate"]) < 1e-9 for r in row["per_k"])
    assert same_verdict(-0.01, 0.02) == HOLDS and same_verdict(0.06, 0.1) == FAILS
    assert same_verdict(0.0, 0.08) == INCONCLUSIVE
    assert combine([HOLDS, HOLDS]) == HOLDS and combine([HOLDS, FAILS]) == FAILS
    assert combine([HOLDS, INCONCLUSIVE]) == INCONCLUSIVE


def test_a_claim_without_a_common_object_is_inconclusive() -> None:
    from l2g.report.claims import check_paper_claim
    from l2g.report.paper_claims import PAPER_CLAIMS, claims_markdown

    claims = {c.id: c for c in PAPER_CLAIMS}
    a = _metrics("l2g", values={"o1": 0.5, "o2": 0.6})
    b = _metrics("gpnet", values={"o1": 0.5, "o2": 0.6})
    for obj in b["objects"].values():  # GPNet left every view without a grasp
        obj["sim_success"] = {k: None for k in obj["sim_success"]}
    row = check_paper_claim(claims["l2g>gpnet"], [a, b])
    assert row["verdict"] == INCONCLUSIVE and row["per_k"][0]["estimate"] is None
    assert "no object with grasps from every run" in claims_markdown([row], "p", "c")


def _objects(seed: int, n: int = 30) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    return {f"o{i}": v for i, v in enumerate(rng.uniform(0.3, 0.6, n))}


def _shifted(values: dict[str, float], shift: float, noise: float = 0.0, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    return {o: v + shift + rng.normal(0, noise) for o, v in values.items()}


def test_ablation_claims_compare_the_variant_with_the_reference_run() -> None:
    from l2g.report.claims import Runs, check_paper_claim
    from l2g.report.paper_claims import PAPER_CLAIMS

    claims = {c.id: c for c in PAPER_CLAIMS}
    base = _objects(5)
    reference = _metrics("l2g", values=base, study="reference", m=100, nn=20, steps=400)
    fps = _metrics("l2g", values=_shifted(base, -0.2), variant="fps", study="ablation")
    main = _metrics("l2g", values=_shifted(base, -0.4))  # the full-budget run: not the reference
    row = check_paper_claim(claims["fps<l2g"], [main, reference, fps])
    assert row["verdict"] == HOLDS
    assert all(r["estimate"] == pytest.approx(0.2) for r in row["per_k"])
    missing = check_paper_claim(claims["fps<l2g"], [main, fps])
    assert missing["verdict"] == "not measured" and "reference study" in missing["reason"]
    # an fps run of the main study (older files said only the variant) is not the ablation's
    old = check_paper_claim(claims["fps<l2g"], [reference, {**fps, "study": "main"}])
    assert old["verdict"] == "not measured" and "ablation study, variant fps" in old["reason"]
    assert str(Runs("l2g", study="ablation", variant="fps")) == (
        "l2g (ablation study, variant fps) on synthetic-test"
    )


def _sweep(model: str, base: dict, shifts: dict, key: str = "m", noise: float = 0.0) -> list:
    """A reference run (m 100, nn 20) of `model` on `base` and one robustness run per swept
    value of `key`, shifted by shifts[value] (per-object noise `noise`)."""
    defaults = {"m": 100, "nn": 20}
    runs = [_metrics(model, values=base, study="reference", steps=400, **defaults)]
    for i, (value, shift) in enumerate(shifts.items()):
        fields = {**defaults, key: value}
        runs.append(_metrics(model, values=_shifted(base, shift, noise, seed=i),
                             study="robustness", steps=400, **fields))  # fmt: skip
    return runs


def test_robustness_claim_holds_fails_or_is_inconclusive() -> None:
    from l2g.report.claims import check_paper_claim
    from l2g.report.paper_claims import PAPER_CLAIMS, claims_markdown

    claims = {c.id: c for c in PAPER_CLAIMS}
    base = _objects(6)
    robust = _sweep("l2g", base, {50: 0.01, 200: -0.02}, noise=0.005)
    row = check_paper_claim(claims["l2g@M=l2g"], robust)
    assert row["verdict"] == HOLDS and row["kind"] == "same"
    assert [(r["at"], r["k"]) for r in row["per_k"]] == [
        (f"M {m}", k) for m in (50, 200) for k in (10, 30, 50, 100)
    ]
    assert "| M 50, 10% |" in claims_markdown([row], "p", "c")
    # a decrease of 20 points at one swept value: the claim over every value does not hold
    row = check_paper_claim(claims["l2g@M=l2g"], _sweep("l2g", base, {50: 0.0, 200: -0.2}))
    assert row["verdict"] == FAILS
    assert {r["at"]: r["verdict"] for r in row["per_k"]} == {"M 50": HOLDS, "M 200": FAILS}
    # 5 points off with a noisy run: the interval lies across the margin
    noisy = _sweep("l2g", base, {50: 0.05}, noise=0.05)
    assert check_paper_claim(claims["l2g@M=l2g"], noisy)["verdict"] == INCONCLUSIVE
    # the nn sweep and the DeCo sweeps have no runs here
    nn = check_paper_claim(claims["l2g@nn=l2g"], robust)
    assert nn["verdict"] == "not measured" and "sweeping nn" in nn["reason"]
    deco = check_paper_claim(claims["l2g_deco@M=l2g_deco"], robust)
    assert deco["verdict"] == "not measured" and "l2g_deco" in deco["reason"]
    swept_nn = _sweep("l2g_deco", base, {10: 0.0, 40: 0.01}, key="nn", noise=0.005)
    row = check_paper_claim(claims["l2g_deco@nn=l2g_deco"], swept_nn)
    assert row["verdict"] == HOLDS and {r["at"] for r in row["per_k"]} == {"nn 10", "nn 40"}


def test_sweep_advantage_covers_the_reference_and_every_swept_value() -> None:
    from l2g.report.claims import PaperClaim, check_paper_claim
    from l2g.report.paper_claims import PAPER_CLAIMS

    claims = {c.id: c for c in PAPER_CLAIMS}
    base = _objects(7)
    gpnet = _metrics("gpnet", values=_shifted(base, -0.15))
    metrics = _sweep("l2g", base, {50: -0.05, 200: -0.1}) + [gpnet]
    row = check_paper_claim(claims["l2g@M>gpnet"], metrics)
    assert row["verdict"] == HOLDS
    assert [r["at"] for r in row["per_k"][::4]] == ["M 100 (reference)", "M 50", "M 200"]
    assert [r["estimate"] for r in row["per_k"][::4]] == pytest.approx([0.15, 0.1, 0.05])
    worse = _sweep("l2g", base, {50: -0.05, 200: -0.3}) + [gpnet]
    assert check_paper_claim(claims["l2g@M>gpnet"], worse)["verdict"] == FAILS
    # no GPNet main run: not measured, whatever the sweep
    assert check_paper_claim(claims["l2g@M>gpnet"], metrics[:-1])["verdict"] == "not measured"
    with pytest.raises(ValueError):  # a claim has either fixed terms or swept points
        PaperClaim("x", "y", "z")


def test_fraction_claim_covers_every_studied_fraction_and_the_main_runs() -> None:
    from l2g.report.claims import check_paper_claim
    from l2g.report.paper_claims import PAPER_CLAIMS, all_claims

    claims = {c.id: c for c in PAPER_CLAIMS}
    base = _objects(8)
    metrics = [
        _metrics("l2g", values=_shifted(base, 0.1)),
        _metrics("gpnet", values=base),
        *(_metrics("l2g", values=_shifted(base, 0.1 - f / 10), fraction=f, study="fractions")
          for f in (0.25, 0.5)),
        *(_metrics("gpnet", values=_shifted(base, -f / 5), fraction=f, study="fractions")
          for f in (0.25, 0.5)),
    ]  # fmt: skip
    row = check_paper_claim(claims["l2g@fraction>gpnet@fraction"], metrics)
    assert row["verdict"] == HOLDS
    assert [r["at"] for r in row["per_k"][::4]] == [
        "fraction 0.25",
        "fraction 0.5",
        "fraction 1 (main runs)",
    ]
    assert check_paper_claim(claims["l2g@0.25>gpnet@1"], metrics)["verdict"] == HOLDS
    missing = check_paper_claim(claims["l2g@fraction>gpnet@fraction"], metrics[:-1])
    assert missing["verdict"] == "not measured" and "fraction 0.5" in missing["reason"]
    # the main runs alone: every study claim is not measured, the main ones are checked
    rows = {r["id"]: r for r in all_claims(metrics[:2], None, n_boot=200)}
    assert rows["l2g>gpnet"]["verdict"] == HOLDS
    studies = ("Sampling ablation", "Robustness", "Sample complexity")
    assert all(r["verdict"] == "not measured" for r in rows.values() if r["section"] in studies)
    assert rows["l2g<<gpnet"]["verdict"] == "not measured"


def test_detectable_difference_matches_the_known_standard_error() -> None:
    """Paired differences of spread sigma over n objects: the bootstrap's standard error is
    sigma / sqrt(n), so the test finds, with 80% power, differences of 2.80 sigma / sqrt(n);
    four times the objects halve it."""
    from l2g.report.claims import detectable

    rng = np.random.default_rng(3)
    for n in (100, 400):
        d = rng.permutation(np.r_[np.zeros(n // 2), np.ones(n // 2)])  # sigma 0.5 exactly
        _, low, high = bootstrap(d, np.zeros(n), n_boot=4000)
        expected = (1.959964 + 0.841621) * 0.5 / np.sqrt(n)
        assert detectable(low, high) == pytest.approx(expected, rel=0.08), n
    assert detectable(-0.1, 0.1) == pytest.approx(2.801585 * 0.1 / 1.959964, rel=1e-5)


def test_claims_table_states_the_detectable_difference_and_the_objects() -> None:
    from l2g.report.claims import PaperClaim, Term, check_paper_claim
    from l2g.report.paper_claims import GPNET, L2G, PROC, claims_markdown

    rng = np.random.default_rng(4)
    objs = [f"o{i}" for i in range(40)]

    def run(model: str, mean: float) -> dict:
        values = np.clip(rng.normal(mean, 0.2, size=len(objs)), 0, 1)
        pairs = zip(objs, values, strict=True)
        per_object = {o: {"sim_success": {"10": float(v)}} for o, v in pairs}
        return {"model": model, "test_set": PROC, "seed": 0, "objects": per_object}

    claim = PaperClaim(
        "x", "L2G beats GPNet", "test", ks=(10,), terms=lambda k: (Term(1.0, L2G, k=k),
                                                                  Term(-1.0, GPNET, k=k))
    )  # fmt: skip
    row = check_paper_claim(claim, [run("l2g", 0.6), run("gpnet", 0.4)])
    (at_k,) = row["per_k"]
    assert at_k["objects"] == 40
    assert 0.05 < at_k["detectable"] < 0.25  # about 2.8 x 0.28 / sqrt(40) = 0.12
    text = claims_markdown([row], "p", "c")
    assert "| detectable | objects | to decide |" in text
    decided = "-" if at_k["verdict"] != "inconclusive" else str(at_k["to_decide"])
    assert f"{100 * at_k['detectable']:.2f} pts | 40 | {decided} |" in text


def test_objects_to_decide_projects_the_test_size_that_finds_the_effect() -> None:
    """The projection: detectable x sqrt(objects / n') reaches the effect's distance from the
    bound at n'; at that size a real effect of that size is found about POWER of the time."""
    from l2g.report.claims import MARGIN, detectable, objects_to_decide, verdict

    se = 0.05 / 1.959964  # an interval of +-0.05
    assert objects_to_decide(0.05, 0.0, 0.1, 40) == int(np.ceil(40 * (2.801585 * se / 0.05) ** 2))
    assert objects_to_decide(0.02, -0.03, 0.07, 40, same=True) == int(
        np.ceil(40 * (2.801585 * se / (MARGIN - 0.02)) ** 2)
    )
    assert objects_to_decide(1.7, 1.65, 1.75, 20, bound=2.0) == int(
        np.ceil(20 * (2.801585 * se / 0.3) ** 2)
    )
    assert objects_to_decide(0.0, -0.1, 0.1, 40) is None  # on the bound: no size decides it
    assert objects_to_decide(-MARGIN, -0.1, 0.0, 40, same=True) is None

    rng = np.random.default_rng(5)
    effect, sigma, n = 0.1, 0.5, 40
    d = effect + sigma * rng.standard_normal(n)
    estimate, low, high = bootstrap(d, np.zeros(n), n_boot=2000)
    need = objects_to_decide(effect, low, high, n)  # the true effect, this sample's spread
    assert need > n and detectable(low, high) > effect
    found = 0
    for _ in range(40):
        sample = effect + sigma * rng.standard_normal(need)
        _, lo, hi = bootstrap(sample, np.zeros(need), n_boot=400)
        found += verdict(lo, hi, 0.0) == "holds"
    assert 0.6 <= found / 40 <= 0.97  # about 0.8, from a spread measured on 40 objects
