"""The claims' bootstrap, by the test design's units (l2g.report.claims: the rule it feeds).

A claim's row is a linear combination of runs' per-object values (a view without a grasp
counted as zero): its estimate is the mean over the test objects of sum_t coef_t x (the
run's value, averaged over its seeds). Its standard error comes from resampling what the
design draws at random:

- on the procedural test set the objects within their category (the set is stratified:
  the same number of test objects per category), so the spread between categories, fixed
  by design, is not counted as noise;
- on the external set the source meshes, each with all of its resting poses together
  (the poses of one mesh are not independent objects);
- the seeds of each run, where it has several: a seed is one training run, shared by every
  object, so a replicate draws whole seeds (the same draw for every term of that run).

Each stratum draws n - 1 of its n units with replacement (and a run n - 1 of its n seeds),
the rescaled bootstrap of Rao and Wu whose variance of a mean is the unbiased one: drawing n
of n shrinks it by (n - 1) / n, a quarter with the 4 objects per category here. A stratum
or run with a single unit adds no spread. The degrees of freedom of the row's t test are
the units less the strata.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

N_BOOT = 4000  # replicates of a row; the standard error, not a tail quantile, is read

STRATIFY = {"synthetic-test": "category"}  # test set -> the per-object field of its strata
CLUSTER = {"external": "mesh"}  # test set -> the per-object field of its clusters


@dataclass(frozen=True)
class Design:
    """Per test object (in the claims' order): its stratum and its cluster (the unit drawn;
    the object itself where it has none); `note` says how the design was read."""

    strata: tuple[Hashable, ...]
    clusters: tuple[Hashable, ...]
    note: str = ""

    def __post_init__(self) -> None:
        if len(self.strata) != len(self.clusters):
            raise ValueError("Design: one stratum and one cluster per object")

    @property
    def df(self) -> int:
        """Units less strata: the degrees of freedom of the row's t test."""
        units = {(s, c) for s, c in zip(self.strata, self.clusters, strict=True)}
        return len(units) - len(set(self.strata))

    def subset(self, keep: np.ndarray) -> Design:
        idx = np.flatnonzero(keep)
        return Design(tuple(self.strata[i] for i in idx), tuple(self.clusters[i] for i in idx),
                      self.note)  # fmt: skip

    def describe(self) -> str:
        """'32 objects in 8 categories', '74 poses of 37 meshes', '30 objects'."""
        n, strata = len(self.strata), len(set(self.strata))
        clusters = len(set(zip(self.strata, self.clusters, strict=True)))
        if clusters < n:
            text = f"{n} poses of {clusters} meshes"
        else:
            text = f"{n} objects"
        if strata > 1:
            text += f" in {strata} categories"
        return text + (f" ({self.note})" if self.note else "")


def free(n: int, note: str = "") -> Design:
    """n units drawn freely (no strata, each its own cluster): clouds, or objects of a set
    whose metrics name no design."""
    return Design((0,) * n, tuple(range(n)), note)


def design_of(test_set: str, objects: Sequence[str], entries: Mapping[str, Any]) -> Design:
    """The design of `test_set` over `objects` from their metrics entries (`entries`: object
    -> its per-object metrics, with "category" and "mesh" where the evaluation wrote them):
    STRATIFY / CLUSTER; objects drawn freely where the field is missing, and said so."""
    notes = []
    strata: list[Hashable] = [0] * len(objects)
    clusters: list[Hashable] = list(objects)
    for table, out, name in ((STRATIFY, strata, "category"), (CLUSTER, clusters, "mesh")):
        field = table.get(test_set)
        if field is None:
            continue
        values = [entries[o].get(field) for o in objects]
        if any(v is None for v in values):
            notes.append(f"no {name} in the metrics: not used")
            continue
        out[:] = values
    return Design(tuple(strata), tuple(clusters), "; ".join(notes))


def object_weights(design: Design, n_boot: int, rng: np.random.Generator) -> np.ndarray:
    """(n_boot, O) weights, each row summing to 1: a replicate's statistic is the weighted
    sum of the per-object values. Within stratum h (N_h of the O objects, n_h clusters),
    n_h - 1 clusters are drawn with replacement (1 when n_h is 1); an object weighs
    (N_h / O) x (its cluster's draws) / (objects in the drawn clusters)."""
    n = len(design.strata)
    out = np.zeros((n_boot, n))
    label = {h: i for i, h in enumerate(dict.fromkeys(design.strata))}
    strata = np.asarray([label[s] for s in design.strata])
    for h in label.values():
        members = np.flatnonzero(strata == h)
        names = list(dict.fromkeys(design.clusters[i] for i in members))
        of = np.array([names.index(design.clusters[i]) for i in members])
        sizes = np.bincount(of, minlength=len(names)).astype(float)
        draws = rng.integers(0, len(names), size=(n_boot, max(1, len(names) - 1)))
        counts = _counts(draws, len(names))
        drawn = counts @ sizes
        out[:, members] = counts[:, of] / drawn[:, None] * (len(members) / n)
    return out


def seed_weights(seeds: int, n_boot: int, rng: np.random.Generator) -> np.ndarray:
    """(n_boot, seeds) weights, rows summing to 1: seeds - 1 of a run's seeds drawn with
    replacement (the one seed, weight 1, where it has only one)."""
    if seeds == 1:
        return np.ones((n_boot, 1))
    draws = rng.integers(0, seeds, size=(n_boot, seeds - 1))
    return _counts(draws, seeds) / (seeds - 1)


def _counts(draws: np.ndarray, n: int) -> np.ndarray:
    """(B, n) how often each of n units is among each row's draws (B, m)."""
    offsets = draws + n * np.arange(len(draws))[:, None]
    return np.bincount(offsets.ravel(), minlength=n * len(draws)).reshape(len(draws), n) * 1.0


@dataclass(frozen=True)
class Estimate:
    """A row's estimate, its bootstrap standard error and the t test's degrees of freedom."""

    estimate: float
    se: float
    df: int


def bootstrap(
    parts: Sequence[tuple[float, Hashable, np.ndarray]],
    design: Design,
    n_boot: int = N_BOOT,
    seed: int = 0,
) -> Estimate:
    """The estimate and standard error of mean over objects of sum coef x values: parts are
    (coef, run, values (S, O) per seed and object), the terms of one run (`run`: any key)
    sharing its seed draws. Objects are those of `design`, in its order, every value finite."""
    mats = [np.atleast_2d(np.asarray(v, float)) for _, _, v in parts]
    if not mats or {m.shape[1] for m in mats} != {len(design.strata)}:
        raise ValueError("bootstrap: the terms must cover the design's objects")
    if not all(np.isfinite(m).all() for m in mats):
        raise ValueError("bootstrap: a value is not finite")
    rng = np.random.default_rng(seed)
    weights = object_weights(design, n_boot, rng)
    seeds: dict[Hashable, int] = {}
    for (_, run, _), m in zip(parts, mats, strict=True):
        if seeds.setdefault(run, m.shape[0]) != m.shape[0]:
            raise ValueError(f"bootstrap: run {run} has terms with other seeds")
    drawn = {run: seed_weights(s, n_boot, rng) for run, s in seeds.items()}
    per_object = np.zeros((n_boot, len(design.strata)))
    for (coef, run, _), m in zip(parts, mats, strict=True):
        per_object += coef * (drawn[run] @ m)
    stats = (weights * per_object).sum(axis=1)
    estimate = float(sum(c * m.mean(0) for (c, _, _), m in zip(parts, mats, strict=True)).mean())
    return Estimate(estimate, float(stats.std(ddof=1)), design.df)
