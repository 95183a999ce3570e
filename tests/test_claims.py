"""The claims evaluator on hand-made per-object metrics: a claim that holds, one that fails,
one within the spread; seeds; the timing ratio; reading per-object metrics."""

from __future__ import annotations

import numpy as np
import pytest

from l2g.claims import FAILS, HOLDS, INCONCLUSIVE, Claim, bootstrap, check, per_object, verdict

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


def _metrics(model, test_set="synthetic-test", seed=0, values=None, variant="full", fraction=1.0):
    """A metrics JSON with per-object sim_success / coverage {k: value} from values[obj]."""
    objects = {
        obj: {
            "sim_success": {str(k): v - 0.001 * k for k in (10, 30, 50, 100)},
            "coverage": {str(k): v / 2 for k in (10, 30, 50, 100)},
        }
        for obj, v in values.items()
    }
    return {"model": model, "test_set": test_set, "seed": seed, "variant": variant,
            "fraction": fraction, "objects": objects}  # fmt: skip


def test_paper_claims_hold_fail_or_are_not_measured() -> None:
    from l2g.claims import PAPER_CLAIMS, check_paper_claim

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
    from l2g.claims import PAPER_CLAIMS, check_paper_claim, combine, same_verdict

    claims = {c.id: c for c in PAPER_CLAIMS}
    rng = np.random.default_rng(4)
    objs = {f"o{i}": v for i, v in enumerate(rng.uniform(0.4, 0.6, 30))}
    noisy = {o: v + rng.normal(0, 0.01) for o, v in objs.items()}
    metrics = [_metrics("l2g", values=objs), _metrics("l2g", values=noisy, variant="no_proj")]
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
    from l2g.claims import PAPER_CLAIMS, check_paper_claim, claims_markdown

    claims = {c.id: c for c in PAPER_CLAIMS}
    a = _metrics("l2g", values={"o1": 0.5, "o2": 0.6})
    b = _metrics("gpnet", values={"o1": 0.5, "o2": 0.6})
    for obj in b["objects"].values():  # GPNet left every view without a grasp
        obj["sim_success"] = {k: None for k in obj["sim_success"]}
    row = check_paper_claim(claims["l2g>gpnet"], [a, b])
    assert row["verdict"] == INCONCLUSIVE and row["per_k"][0]["estimate"] is None
    assert "no object with grasps from every run" in claims_markdown([row], "p", "c")
