"""The claims on hand-made metrics where the answer is known: the row tests and the
combination rule, an abstaining model that does not win by abstaining, the design's
resampling (strata, clusters, seeds), the variance components and the paper's power, the
projection, the study claims, every claim of PAPER_CLAIMS against its true rows, the
paper's words, and claims.md with the commits of its rules and metrics."""

from __future__ import annotations

import math
import re
import subprocess
import zlib
from pathlib import Path

import numpy as np
import pytest
from claims_data import (
    EXTERNAL_OBJECTS,
    KS,
    SYNTHETIC_OBJECTS,
    base_values,
    metrics,
    shifted,
    universe,
)

from l2g.report.claims import (
    FAILS,
    HOLDS,
    INCONCLUSIVE,
    MARGIN,
    NOT_MEASURED,
    PaperClaim,
    Rule,
    Runs,
    Term,
    check_paper_claim,
    combine,
    holm,
    holm_adjusted,
    interval,
    p_values,
    paper_scale_margin,
    per_object,
    projection,
)
from l2g.report.evidence import Components, components, detectable, objects_to_decide, power
from l2g.report.paper_claims import PAPER_CLAIMS, TIMING_CLAIMS, check_timing_claim
from l2g.report.resampling import (
    Design,
    Estimate,
    bootstrap,
    design_of,
    object_weights,
    seed_weights,
)

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT.parent / "shared" / "paper" / "l2g-paper.tex"
CLAIMS = {c.id: c for c in PAPER_CLAIMS}


def test_a_rows_p_values_follow_its_rule() -> None:
    big = 10**9  # degrees of freedom: the normal's tail
    est = Estimate(0.1, 0.05, big)
    p_hold, p_fail = p_values(est, Rule.of("greater"))
    assert p_hold == pytest.approx(0.02275, abs=1e-5) and p_fail == pytest.approx(0.97725, abs=1e-5)
    # 'same' within +-MARGIN: two one-sided tests; beyond it, the smaller p doubled
    assert p_values(Estimate(0.0, 0.001, big), Rule.of("same"))[0] < 1e-10
    p_hold, p_fail = p_values(Estimate(0.05, 0.01, big), Rule.of("same"))
    assert p_hold > 0.99 and p_fail == pytest.approx(2 * 0.5 * math.erfc(3.4 / math.sqrt(2)))
    assert Rule.of("at_least") == Rule(-MARGIN, math.inf)
    assert Rule.of("at_most") == Rule(-math.inf, MARGIN)
    assert p_values(Estimate(0.3, 0.1, 0), Rule.of("greater")) == (1.0, 1.0)  # no test
    assert p_values(Estimate(0.3, 0.0, 5), Rule.of("greater")) == (0.0, 1.0)  # no spread
    assert p_values(None, Rule.of("greater")) == (1.0, 1.0)
    low, high = interval(Estimate(0.1, 0.05, big))
    assert (low, high) == pytest.approx((0.1 - 1.959964 * 0.05, 0.1 + 1.959964 * 0.05))
    with pytest.raises(ValueError):
        Rule.of("bigger")


def test_holm_and_the_combination_rule() -> None:
    assert holm([0.001, 0.02, 0.04], 0.05) == [True, True, True]
    assert holm([0.01, 0.03], 0.025) == [True, False]
    assert holm([0.03, 0.01], 0.025) == [False, True]
    assert holm_adjusted([0.01, 0.03, 0.02]) == pytest.approx([0.03, 0.04, 0.04])
    assert combine([0.01, 0.02], [0.9, 0.9]) == (HOLDS, [HOLDS, HOLDS])
    assert combine([0.01, 0.5], [0.9, 0.5]) == (INCONCLUSIVE, [HOLDS, INCONCLUSIVE])
    # a row beyond its bound at 2% fails alone, not among 12 rows (Holm: 2.5% / 12)
    assert combine([0.9], [0.02]) == (FAILS, [FAILS])
    assert combine([0.9] * 12, [0.02] + [0.9] * 11)[0] == INCONCLUSIVE
    assert combine([0.9] * 12, [0.001] + [0.9] * 11)[0] == FAILS


def _beats_claim(ks: tuple = (10,), kind: str = "greater", test_set: str = "synthetic-test"):
    a, b = Runs("l2g", test_set), Runs("gpnet", test_set)
    return PaperClaim("x", "L2G beats GPNet", "test", ks=ks, kind=kind,
                      terms=lambda k: (Term(1.0, a, k=k), Term(-1.0, b, k=k)))  # fmt: skip


def test_an_abstaining_model_does_not_win_by_abstaining() -> None:
    """L2G proposes nothing on 16 of the 32 objects (two of each category), where GPNet
    succeeds half the time; on the other 16 it is 5 points ahead. Left out, L2G looks ahead
    (+5 on 16 objects); counted as zero, it is behind: (16 x 0.05 - 16 x 0.5) / 32 = -22.5."""
    base = {o: 0.5 for o in SYNTHETIC_OBJECTS}
    abstain = SYNTHETIC_OBJECTS[0::4] + SYNTHETIC_OBJECTS[1::4]
    l2g = metrics("l2g", shifted(base, 0.05, noise=0.01, seed=1, abstain=abstain))
    gpnet = metrics("gpnet", shifted(base, 0.0, noise=0.01, seed=2))
    row = check_paper_claim(_beats_claim(), [l2g, gpnet], n_boot=500)
    (r,) = row["per_k"]
    assert r["left_out"] == pytest.approx(0.05) and r["left_out_objects"] == 16
    assert r["estimate"] == pytest.approx(-0.225) and r["objects"] == 32
    assert row["verdict"] == FAILS
    _, zero = per_object([l2g], "sim_success", 10)
    _, left = per_object([l2g], "sim_success", 10, zero=False)
    assert np.isnan(left).sum() == 16 and (zero == 0).sum() == 16


def test_a_claim_that_holds_fails_or_is_inconclusive() -> None:
    base = base_values(SYNTHETIC_OBJECTS, 3)
    gpnet = metrics("gpnet", shifted(base, 0.0, noise=0.05, seed=1))
    ahead = metrics("l2g", shifted(base, 0.2, noise=0.05, seed=2))
    behind = metrics("l2g", shifted(base, -0.2, noise=0.05, seed=3))
    noisy = metrics("l2g", {o: e for o, e in shifted(base, 0.0, noise=0.2, seed=4).items()})
    claim = _beats_claim(ks=KS)
    assert check_paper_claim(claim, [ahead, gpnet], n_boot=500)["verdict"] == HOLDS
    assert check_paper_claim(claim, [behind, gpnet], n_boot=500)["verdict"] == FAILS
    row = check_paper_claim(claim, [noisy, gpnet], n_boot=500)
    assert row["verdict"] in (INCONCLUSIVE, HOLDS, FAILS)  # pairs of views: no object spread
    for r in check_paper_claim(claim, [ahead, gpnet], n_boot=500)["per_k"]:
        assert r["estimate"] == pytest.approx(0.2) and r["units"] == "32 objects in 8 categories"


def test_stratified_resampling_keeps_each_category_and_its_variance() -> None:
    """Each replicate keeps every stratum's share of the weight; its variance of a mean is
    the unbiased stratified one, sum_h (N_h / N)^2 s_h^2 / n_h."""
    strata = ("a",) * 4 + ("b",) * 4 + ("c",) * 2
    design = Design(strata, tuple(range(10)))
    weights = object_weights(design, 20000, np.random.default_rng(0))
    for h, share in (("a", 0.4), ("b", 0.4), ("c", 0.2)):
        members = [i for i, s in enumerate(strata) if s == h]
        np.testing.assert_allclose(weights[:, members].sum(1), share)
        drawn = (weights[:, members] > 0).sum(1)
        assert drawn.max() <= len(members) - 1  # n - 1 of its n objects
    values = np.array([0.1, 0.5, 0.3, 0.9, 0.2, 0.2, 0.6, 0.4, 1.0, 0.0])
    expected = sum(
        (np.sum(np.array(strata) == h) / 10) ** 2
        * np.var(values[np.array(strata) == h], ddof=1)
        / np.sum(np.array(strata) == h)
        for h in "abc"
    )
    assert np.var(weights @ values) == pytest.approx(expected, rel=0.05)
    assert design.df == 7 and design.describe() == "10 objects in 3 categories"


def test_clustered_resampling_draws_the_poses_of_a_mesh_together() -> None:
    clusters = tuple(i // 2 for i in range(10))  # five meshes, two poses each
    design = Design((0,) * 10, clusters)
    weights = object_weights(design, 5000, np.random.default_rng(1))
    np.testing.assert_allclose(weights.sum(1), 1.0)
    np.testing.assert_array_equal(weights[:, 0::2], weights[:, 1::2])  # a mesh's poses together
    assert ((weights[:, 0::2] > 0).sum(1) <= 4).all()
    # poses of a mesh that agree: the spread is the meshes', 5 of them, not 10 objects'
    values = np.repeat([0.0, 0.2, 0.4, 0.6, 0.8], 2)
    expected = np.var([0.0, 0.2, 0.4, 0.6, 0.8], ddof=1) / 5
    assert np.var(weights @ values) == pytest.approx(expected, rel=0.06)
    assert design.df == 4 and design.describe() == "10 poses of 5 meshes"
    entries = {o: {"mesh": o.split("-")[0], "category": "blob"} for o in EXTERNAL_OBJECTS}
    read = design_of("external", EXTERNAL_OBJECTS, entries)
    assert read.describe() == "40 poses of 20 meshes"
    old = design_of("external", EXTERNAL_OBJECTS, {o: {} for o in EXTERNAL_OBJECTS})
    assert old.note == "no mesh in the metrics: not used" and old.df == 39


def test_seeds_are_drawn_whole() -> None:
    """Two seeds of a run that differ by 0.2 on every object: each replicate takes one of
    them for every object (n - 1 of 2), so the run's spread is 0.1 whatever the objects."""
    weights = seed_weights(2, 1000, np.random.default_rng(2))
    assert set(map(tuple, weights)) <= {(1.0, 0.0), (0.0, 1.0)}
    base = np.linspace(0.2, 0.8, 32)
    design = Design(tuple(i // 4 for i in range(32)), tuple(range(32)))
    est = bootstrap([(1.0, "a", np.stack([base, base + 0.2])), (-1.0, "b", base[None])],
                    design, n_boot=4000)  # fmt: skip
    assert est.estimate == pytest.approx(0.1) and est.se == pytest.approx(0.1, rel=0.03)
    assert seed_weights(1, 3, np.random.default_rng(0)).tolist() == [[1.0]] * 3


def test_variance_components_recover_known_values() -> None:
    rng = np.random.default_rng(3)
    meshes, poses, views = 400, 2, 3
    mesh = rng.normal(0, 0.3, meshes).repeat(poses)
    pose = rng.normal(0, 0.2, meshes * poses)
    data = (mesh + pose)[:, None] + rng.normal(0, 0.4, (meshes * poses, views))
    got = components(data, data.mean(1), [0] * len(data), np.arange(meshes).repeat(poses))
    assert got.meshes == pytest.approx(0.09, rel=0.2)
    assert got.objects == pytest.approx(0.04, rel=0.3)
    assert got.views == pytest.approx(0.16, rel=0.1)
    assert not got.bound
    flat = components(None, data.mean(1), [0] * len(data), list(range(len(data))))
    assert flat.bound and flat.meshes == 0.0  # without views: an upper bound on objects
    assert flat.objects == pytest.approx(np.var(data.mean(1), ddof=1), rel=1e-9)


def test_the_papers_power_at_its_own_effect() -> None:
    """Components (objects 0.09, views 0.16) on the extended test set (30 objects x 5 views):
    se = sqrt(0.09 / 30 + 0.16 / 150); L2G's 21.9 points over GPNet at 100% is found with
    Phi(0.219 / se - t(0.975, 29)) = 92% power, its 4.0 points at 10% with 8%."""
    comps = Components(0.0, 0.09, 0.16)
    se = comps.se(30, 30, 5)
    assert se == pytest.approx(math.sqrt(0.09 / 30 + 0.16 / 150))
    assert power(0.219, 0.0, math.inf, se, 29) == pytest.approx(0.917, abs=0.005)
    assert power(0.04, 0.0, math.inf, se, 29) == pytest.approx(0.078, abs=0.003)
    assert power(0.0, -0.016, 0.016, se, 29) == 0.0  # 'same' at this spread: never
    from l2g.report.claims import paper_power

    terms = (Term(1.0, Runs("l2g"), k=100), Term(-1.0, Runs("gpnet"), k=100))
    got = paper_power(terms, Rule.of("greater"), comps, "extended")
    assert got["effect"] == pytest.approx(0.219) and got["power"] == pytest.approx(0.917, abs=0.005)
    assert paper_power(terms, Rule.of("greater"), comps, "YCB-76")["effect"] == pytest.approx(0.204)
    ref = (Term(1.0, Runs("l2g", study="reference"), k=10), Term(-1.0, Runs("gpnet"), k=10))
    assert paper_power(ref, Rule.of("greater"), comps, "extended") is None  # a plot only


def test_detectable_and_the_projection_with_its_range() -> None:
    assert detectable(0.1, 10**9) == pytest.approx(2.801585 * 0.1, rel=1e-5)
    assert objects_to_decide(0.05, 0.05, 40) == pytest.approx(40 * 2.801585**2)
    assert objects_to_decide(0.0, 0.05, 40) == math.inf
    row = {"estimate": 0.05, "se": 0.05, "objects": 40, "low": -0.05, "high": 0.15}
    got = projection(row, Rule.of("greater"), rows=1)
    assert got["point"] == pytest.approx(40 * 2.801585**2)
    assert got["least"] == pytest.approx(40 * (2.801585 * 0.05 / 0.15) ** 2, rel=1e-3)
    assert got["most"] == math.inf  # the interval reaches 0
    below = {"estimate": -0.1, "se": 0.04, "objects": 40, "low": -0.18, "high": -0.02}
    got = projection(below, Rule.of("greater"), rows=4)  # toward "does not hold": 2.5% / 4
    z = 2.497705 + 0.841621
    assert got["point"] == pytest.approx(40 * (z * 0.04 / 0.1) ** 2, rel=1e-4)
    assert got["most"] == pytest.approx(40 * (z * 0.04 / 0.02) ** 2, rel=1e-3)


def test_paper_scale_margin_and_paper_figures() -> None:
    from l2g.report.paper_figures import paper_value

    assert paper_scale_margin() == pytest.approx((0.014, 0.018, 0.016))
    assert paper_value(Runs("l2g"), "sim_success", 10, "extended") == 91.0
    assert paper_value(Runs("gpnet"), "coverage", 100, "YCB-8") == 18.6
    assert paper_value(Runs("l2g_deco"), "sim_success", 50, "YCB-76") == 43.9
    assert paper_value(Runs("l2g_deco"), "coverage", 50, "YCB-76") is None  # simulation only
    assert paper_value(Runs("l2g", study="fractions", fraction=0.25), "sim_success", 10,
                       "extended") == 89.7  # fmt: skip
    assert paper_value(Runs("l2g", study="fractions", fraction=0.25), "sim_success", 30,
                       "extended") is None  # fmt: skip
    assert paper_value(Runs("l2g", variant="fps", study="ablation"), "sim_success", 10,
                       "extended") is None  # fmt: skip


def _norm(text: str) -> str:
    return re.sub(r"\s+", " ", text)


@pytest.mark.skipif(not PAPER.is_file(), reason="the paper's source is not beside the checkout")
def test_every_claim_quotes_the_paper_verbatim() -> None:
    tex = _norm(PAPER.read_text())
    for claim in (*PAPER_CLAIMS, *TIMING_CLAIMS):
        assert claim.quote and _norm(claim.quote) in tex, claim.id


def _effect(key: str, k: int) -> float:
    """A run's designed shift at k: distinct, fixed, between -0.3 and 0.3."""
    return (zlib.crc32(f"{key}@{k}".encode()) % 6000) / 10000.0 - 0.3


def _truth(claim: PaperClaim, runs: list) -> list[float]:
    """Each row's estimate from the hand-made per-object values counted as zero, computed
    here from the metrics dicts: mean over objects of sum coef x value."""
    out = []
    for point in claim.points(runs):
        for k in claim.ks:
            total = None
            for term in point.terms(k):
                (run,) = [m for m in runs if term.runs.matches(m)]
                values = np.array([run["objects"][o]["counted_as_zero"][term.metric][str(term.k)]
                                   for o in sorted(run["objects"])])  # fmt: skip
                total = term.coef * values if total is None else total + term.coef * values
            out.append(float(total.mean()))
    return out


PAPER_LIKE = {  # run key -> its shift at k: the paper's picture, where most claims hold
    "gpnet@synthetic-test": lambda k: -0.002 * k,
    "gpnet_deco@synthetic-test": lambda k: 0.1 - 0.002 * k,
    "l2g@synthetic-test": lambda k: 0.2 - 0.0005 * k,
    "l2g_deco@synthetic-test": lambda k: 0.25 - 0.0005 * k,
    "l2g.ref": lambda k: 0.1, "l2g.fps": lambda k: 0.0,
    "l2g.no_proj": lambda k: 0.0 if k < 100 else 0.1,
    "l2g.no_sample": lambda k: 0.15 if k < 50 else 0.05, "l2g.m25": lambda k: 0.105,
    "l2g.m100": lambda k: 0.04, "l2g.nn5": lambda k: 0.095, "l2g.nn20": lambda k: 0.105,
    "l2g_deco.ref": lambda k: 0.2, "l2g_deco.m25": lambda k: 0.205, "l2g_deco.m100": lambda k: 0.14,
    "l2g_deco.nn5": lambda k: 0.195, "l2g_deco.nn20": lambda k: 0.205,
    "l2g.f0.25": lambda k: 0.15, "l2g.f0.5": lambda k: 0.18, "gpnet.f0.25": lambda k: -0.05,
    "gpnet.f0.5": lambda k: -0.03, "l2g_deco.f0.25": lambda k: 0.2, "l2g_deco.f0.5": lambda k: 0.2,
    "gpnet_deco.f0.25": lambda k: 0.3, "gpnet_deco.f0.5": lambda k: 0.1,
    "l2g@external": lambda k: 0.2, "gpnet@external": lambda k: 0.0,
    "l2g_deco@external": lambda k: 0.21, "gpnet_deco@external": lambda k: 0.192,
}  # fmt: skip


def test_every_claim_against_its_true_rows() -> None:
    """Every claim of PAPER_CLAIMS on hand-made metrics of every run, twice: with designed
    shifts drawn at random (L2G abstaining on two objects of each set, its views counted as
    zero), where most claims fail, and in the paper's picture, where most hold; a tiny
    spread. Each row's estimate is the mean over objects of its terms' values counted as
    zero, and the verdict the one its rows' positions say (holds when each lies inside its
    bounds, does not hold when one lies beyond); a claim with a row near a bound is left
    out of the check."""
    verdicts = []
    for effect, abstain in ((_effect, True), (lambda key, k: PAPER_LIKE[key](k), False)):
        runs = universe(effect, noise=0.0005, abstain=abstain)
        for claim in PAPER_CLAIMS:
            row = check_paper_claim(claim, runs, n_boot=300)
            truth = _truth(claim, runs)
            got = [r["estimate"] for r in row["per_k"]]
            assert got == pytest.approx(truth, abs=1e-9), claim.id
            sides = []
            for r, t in zip(row["per_k"], truth, strict=True):
                ends = [e for e in (r["lo"], r["hi"]) if math.isfinite(e)]
                near = min(abs(t - e) for e in ends) < 0.004
                sides.append(None if near else r["lo"] < t < r["hi"])
            if None in sides:
                continue
            expected = HOLDS if all(sides) else FAILS
            assert row["verdict"] == expected, (claim.id, truth)
            verdicts.append(expected)
    assert verdicts.count(HOLDS) >= 20 and verdicts.count(FAILS) >= 20


def test_ablation_claims_compare_the_variant_with_the_reference_run() -> None:
    base = base_values(SYNTHETIC_OBJECTS, 5)
    reference = metrics("l2g", shifted(base, 0.0, 0.01, 1), study="reference", m=50, nn=10)
    fps = metrics("l2g", shifted(base, -0.2, 0.01, 2), variant="fps", study="ablation")
    main = metrics("l2g", shifted(base, -0.4, 0.01, 3))  # the full-budget run: not the reference
    row = check_paper_claim(CLAIMS["fps<l2g"], [main, reference, fps], n_boot=300)
    assert row["verdict"] == HOLDS
    assert all(r["estimate"] == pytest.approx(0.2) for r in row["per_k"])
    missing = check_paper_claim(CLAIMS["fps<l2g"], [main, fps])
    assert missing["verdict"] == NOT_MEASURED and "reference study" in missing["reason"]
    old = check_paper_claim(CLAIMS["fps<l2g"], [reference, {**fps, "study": "main"}])
    assert old["verdict"] == NOT_MEASURED and "ablation study, variant fps" in old["reason"]


def _sweep(model: str, shifts: dict, key: str = "m") -> list:
    base = base_values(SYNTHETIC_OBJECTS, 6)
    defaults = {"m": 50, "nn": 10}
    runs = [metrics(model, shifted(base, 0.0, 0.002, 0), study="reference", steps=300,
                    **defaults)]  # fmt: skip
    for i, (value, shift) in enumerate(shifts.items()):
        runs.append(metrics(model, shifted(base, shift, 0.002, i + 1), study="robustness",
                            steps=300, **{**defaults, key: value}))  # fmt: skip
    return runs


def test_mild_dependence_on_m_with_a_decrease_at_the_highest() -> None:
    """'A mild dependence on M, with a decrease for very high values': M 25 the same as the
    reference, M 100 lower; an M 100 that is higher does not hold; no M above the default:
    the decrease is not measured."""
    claim = CLAIMS["l2g@M"]
    row = check_paper_claim(claim, _sweep("l2g", {25: 0.0, 100: -0.2}), n_boot=300)
    assert row["verdict"] == HOLDS
    assert {(r["at"], r["kind"]) for r in row["per_k"]} == {
        ("M 25", "same"),
        ("M 100 (highest: below the reference)", "greater"),
    }
    up = check_paper_claim(claim, _sweep("l2g", {25: 0.0, 100: 0.2}), n_boot=300)
    assert up["verdict"] == FAILS
    low = check_paper_claim(claim, _sweep("l2g", {25: 0.0}), n_boot=300)
    assert low["verdict"] == NOT_MEASURED and "above its default" in low["reason"]
    nn = check_paper_claim(CLAIMS["l2g@nn=l2g"], _sweep("l2g", {5: 0.0, 20: 0.0}, "nn"))
    assert nn["verdict"] == HOLDS  # robust: the same at every nn (a spread far below 1.6)
    off = check_paper_claim(CLAIMS["l2g@nn=l2g"], _sweep("l2g", {5: 0.0, 20: 0.05}, "nn"))
    assert off["verdict"] == FAILS


def test_sample_complexity_claims_read_success_at_10() -> None:
    base = base_values(SYNTHETIC_OBJECTS, 8)
    runs = [
        metrics("gpnet", shifted(base, 0.0, 0.01, 1)),
        metrics("l2g", shifted(base, 0.1, 0.01, 2), study="fractions", fraction=0.25),
    ]
    row = check_paper_claim(CLAIMS["l2g@0.25>gpnet@1"], runs, n_boot=300)
    assert row["verdict"] == HOLDS and [r["k"] for r in row["per_k"]] == [10]
    (r,) = row["per_k"]
    assert r["paper"]["effect"] == pytest.approx(0.027)  # 89.7 against 87.0
    fractions = check_paper_claim(CLAIMS["l2g@fraction>gpnet@fraction"], runs)
    assert fractions["verdict"] == NOT_MEASURED  # GPNet has no fractions run here


def test_the_mean_over_k_row() -> None:
    """'Lower in most of the settings': one row, the mean over the four k of the difference."""
    base = base_values(EXTERNAL_OBJECTS, 9)
    up = {10: -0.1, 30: 0.2, 50: 0.2, 100: 0.2}
    runs = [
        metrics("l2g_deco", shifted(base, lambda k: up[k], 0.01, 1), "external"),
        metrics("gpnet_deco", shifted(base, 0.0, 0.01, 2), "external"),
    ]
    row = check_paper_claim(CLAIMS["l2g_deco>gpnet_deco_unseen"], runs, n_boot=300)
    (r,) = row["per_k"]
    assert r["k"] is None and r["estimate"] == pytest.approx(0.125) and row["verdict"] == HOLDS
    assert r["units"] == "40 poses of 20 meshes"


def test_the_timing_claim() -> None:
    rng = np.random.default_rng(10)
    fast = list(10.0 * np.exp(rng.normal(0, 0.1, 20)))
    slow = list(500.0 * np.exp(rng.normal(0, 0.3, 20)))
    timing = {"models": {"l2g": {"ms": fast}, "gpnet": {"ms": slow}}}
    row = check_timing_claim(TIMING_CLAIMS[0], timing, n_boot=500)
    (r,) = row["per_k"]
    assert row["verdict"] == HOLDS and r["estimate"] == pytest.approx(
        np.mean(np.log10(slow)) - np.mean(np.log10(fast))
    )
    assert (
        r["paper"]["effect"] == pytest.approx(math.log10(50.861 / 0.339))
        and r["paper"]["power"] > 0.99
    )
    swapped = {"models": {"l2g": {"ms": slow}, "gpnet": {"ms": fast}}}
    assert check_timing_claim(TIMING_CLAIMS[0], swapped, n_boot=500)["verdict"] == FAILS
    assert check_timing_claim(TIMING_CLAIMS[0], None)["verdict"] == NOT_MEASURED


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=repo, check=True, capture_output=True,
                          text=True).stdout.strip()  # fmt: skip


def test_claims_md_names_the_commits_of_its_rules_and_metrics(tmp_path: Path) -> None:
    from l2g.report.claims_md import RULE_FILES, claims_markdown, order_line, rules_commit

    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    _git(repo, "config", "user.email", "t@t")
    _git(repo, "config", "user.name", "t")
    for path in RULE_FILES:
        (repo / path).parent.mkdir(parents=True, exist_ok=True)
        (repo / path).write_text("rules\n")
    _git(repo, "add", ".")
    _git(repo, "commit", "-qm", "rules")
    rules = _git(repo, "rev-parse", "--short", "HEAD")
    (repo / "other.txt").write_text("x")
    _git(repo, "add", ".")
    _git(repo, "commit", "-qm", "a run")
    run = _git(repo, "rev-parse", "--short", "HEAD")
    assert rules_commit(repo) == rules
    assert "comes first" in order_line(repo, rules, [run, run])
    (repo / RULE_FILES[0]).write_text("rules changed\n")
    _git(repo, "commit", "-qam", "rules after the run")
    later = rules_commit(repo)
    line = order_line(repo, later, [run])
    assert f"`{later}`" in line and "changed after those metrics" in line
    (repo / RULE_FILES[1]).write_text("uncommitted\n")
    assert rules_commit(repo) == later + "+changes"
    assert "cannot be checked" in order_line(repo, later + "+changes", [run])
    rows = [check_paper_claim(CLAIMS["l2g>gpnet"], universe(_effect), n_boot=200)]
    text = claims_markdown(rows, "p", "c", order=line)
    assert (
        line in text and "## Summary" in text and "Paper: “The results reported in Table I" in text
    )
