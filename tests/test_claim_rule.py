"""The combination rule's error rates, simulated for every claim shape of PAPER_CLAIMS (a
shape: the kinds of its rows, in order), on the designs of the two test sets (32 objects in
8 categories; 74 poses of 37 meshes), with the bootstrap, the row tests and `combine` that
the claims use.

Scenarios, each row's true value set relative to its bounds (l2g.report.claims.Rule):
- "at the bound": every row on its bound (0 for 'greater', +margin for 'same' and
  'minimal', -margin for 'equal or better'): both a "holds" and a "does not hold" are wrong;
- "one at the bound": one row on its bound, the others far inside: a "holds" is wrong (the
  least favourable case for the intersection-union test);
- "effect 0": every row's true difference 0, for shapes with a margin (inside their bounds):
  a "does not hold" is wrong.
The rates must stay at most 5% (the rule's nominal rate is 2.5% each way)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from l2g.report.claims import FAILS, HOLDS, MARGIN, Rule, combine, p_values
from l2g.report.resampling import Design, Estimate, object_weights

EXPERIMENTS, REPLICATES = 800, 200
SYNTHETIC = Design(tuple(i // 4 for i in range(32)), tuple(range(32)))
EXTERNAL = Design((0,) * 74, tuple(i // 2 for i in range(74)))


def _weights(design: Design, seed: int) -> np.ndarray:
    """(E, B, O): each experiment's bootstrap replicates (independent draws, made at once)."""
    rng = np.random.default_rng(seed)
    weights = object_weights(design, EXPERIMENTS * REPLICATES, rng)
    return weights.reshape(EXPERIMENTS, REPLICATES, -1)


WEIGHTS: dict[int, np.ndarray] = {}


def _data(design: Design, truth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(E, O, R) per-object differences with the given true row values: a category (or
    mesh) effect, an object effect shared across the rows (correlation 0.6) and heavy-tailed
    noise (t, 5 df), centred so that each row's mean over objects has expectation `truth`."""
    objects, rows = len(design.strata), len(truth)
    cluster = np.unique(np.asarray(design.clusters), return_inverse=True)[1]
    strata = np.unique(np.asarray(design.strata), return_inverse=True)[1]
    scale = math.sqrt(3.0 / 5.0)  # a t with 5 df has variance 5 / 3
    shared = rng.standard_t(5, size=(EXPERIMENTS, objects, 1)) * scale * math.sqrt(0.6)
    own = rng.standard_t(5, size=(EXPERIMENTS, objects, rows)) * scale * math.sqrt(0.4)
    mesh = rng.normal(0, 0.15, size=(EXPERIMENTS, cluster.max() + 1, 1))[:, cluster]
    levels = strata.max() + 1
    fixed = (np.linspace(-0.2, 0.2, levels) if levels > 1 else np.zeros(1))[strata]  # by design
    fixed = fixed[None, :, None]
    return truth[None, None, :] + 0.3 * (shared + own) + mesh + fixed


def simulate(kinds: tuple[str, ...], truth: np.ndarray, design: Design, seed: int) -> dict:
    """The shares of experiments in which the claim holds and does not hold."""
    key = id(design)
    if key not in WEIGHTS:
        WEIGHTS[key] = _weights(design, 7)
    weights = WEIGHTS[key]
    rng = np.random.default_rng(seed)
    data = _data(design, truth, rng)
    estimates = data.mean(axis=1)  # (E, R)
    stats = np.matmul(weights, data)
    se = stats.std(axis=1, ddof=1)
    rules = [Rule.of(k) for k in kinds]
    # p_values takes arrays: every experiment's row r at once
    ps = [p_values(Estimate(estimates[:, r], se[:, r], design.df), rule)
          for r, rule in enumerate(rules)]  # fmt: skip
    out = {HOLDS: 0, FAILS: 0}
    for e in range(EXPERIMENTS):
        verdict, _ = combine([float(p[0][e]) for p in ps], [float(p[1][e]) for p in ps])
        if verdict in out:
            out[verdict] += 1
    return {v: n / EXPERIMENTS for v, n in out.items()}


def _bound(kind: str) -> float:
    rule = Rule.of(kind)
    return rule.lo if kind in ("greater", "at_least") else rule.hi


def _inside(kind: str) -> float:
    return {"greater": 0.6, "same": 0.0, "at_least": 0.6, "at_most": -0.6}[kind]


def claim_shapes() -> dict[tuple[str, ...], str]:
    """Every claim's shape (its rows' kinds, from its points on a full hand-made set of
    metrics) and the section of its first claim; the timing claim's one 'greater' row."""
    from claims_data import universe

    from l2g.report.paper_claims import PAPER_CLAIMS

    metrics, shapes = universe(), {}
    for claim in PAPER_CLAIMS:
        points = claim.points(metrics)
        kinds = tuple(p.kind or claim.kind for p in points for _ in claim.ks)
        shapes.setdefault(kinds, claim.section)
    shapes.setdefault(("greater",), "Time complexity")
    return shapes


def rates_table() -> list[dict]:
    """The simulated rates of every shape and scenario (what the README prints)."""
    out = []
    for kinds, section in sorted(claim_shapes().items(), key=lambda kv: (len(kv[0]), kv[0])):
        design = EXTERNAL if section.startswith("Generalization") else SYNTHETIC
        bound = np.array([_bound(k) for k in kinds])
        inside = np.array([_inside(k) for k in kinds])
        scenarios = [("at the bound", bound, (HOLDS, FAILS))]
        if len(kinds) > 1:
            one = inside.copy()
            one[-1] = bound[-1]
            scenarios.append(("one at the bound", one, (HOLDS,)))
        if any(k != "greater" for k in kinds):
            zero = np.array([0.0 if k != "greater" else _inside(k) for k in kinds])
            scenarios.append(("effect 0", zero, (FAILS,)))
        for name, truth, wrong in scenarios:
            got = simulate(kinds, truth, design, seed=len(out))
            out.append({"shape": kinds, "section": section, "scenario": name,
                        "false holds": got[HOLDS] if HOLDS in wrong else None,
                        "false fails": got[FAILS] if FAILS in wrong else None})  # fmt: skip
    return out


def test_every_claim_shape_errs_at_most_5_percent_each_way() -> None:
    table = rates_table()
    assert len({r["shape"] for r in table}) >= 8  # the claims' shapes, 1 to 12 rows
    for r in table:
        for what in ("false holds", "false fails"):
            if r[what] is not None:
                assert r[what] <= 0.05, r


def test_one_bad_row_of_twelve_under_no_true_effect() -> None:
    """Twelve 'greater' rows with no true effect: by chance some row looks bad; the claim is
    declared false at the stated rate (<= 2.5%, up to simulation noise), where the old rule
    (a row whose 95% interval lies below 0 sinks the claim) did so far more often."""
    kinds = ("greater",) * 12
    got = simulate(kinds, np.zeros(12), SYNTHETIC, seed=99)
    assert got[FAILS] <= 0.035 and got[HOLDS] <= 0.01
    rng = np.random.default_rng(99)  # the old rule on the same kind of data
    data = _data(SYNTHETIC, np.zeros(12), rng)
    est = data.mean(axis=1)
    se = np.matmul(WEIGHTS[id(SYNTHETIC)], data).std(axis=1, ddof=1)
    old = ((est + 2.064 * se) < 0).any(axis=1).mean()
    assert old > 0.06 and got[FAILS] < old / 2


def test_a_same_claim_at_no_difference_needs_a_spread_below_the_margin() -> None:
    """'The same' at a true difference of 0 holds only when the standard error is well below
    the margin: never at this spread, nearly always at a tenth of the margin."""
    wide = simulate(("same",), np.zeros(1), SYNTHETIC, seed=5)
    assert wide[HOLDS] == 0.0 and wide[FAILS] <= 0.05
    assert MARGIN == pytest.approx(0.016)
