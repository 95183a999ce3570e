"""What a test of a given size can decide: the variance components of a claim's row, the
power of the paper's own test sets at the paper's own effects, the smallest difference this
test finds and the projected test size that would decide a row (l2g.report.claims).

Variance components, per row, from the per-view paired differences d (a view without a
grasp counted as zero; method of moments, negative estimates set to 0):
- within an object, between its views: the pooled variance of d about the object's mean;
- between objects (within their category on the procedural set, within their mesh on the
  external set): the variance of the object means less the views' share;
- between meshes (external set): the variance of the mesh means less the objects' share.
The standard error of a test of M meshes, P objects (poses) and V views per object is then
sqrt(mesh / M + object / P + view / (P V)). Without per-view values (metrics written before
the evaluation kept them) the object means carry the views' share too: the standard error
is then an upper bound and the power a lower one (marked ">=").

Power: a normal approximation with the t test's critical value, at each finite end of the
row's bound (both ends, as two one-sided tests, for a 'same' row).
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

POWER = 0.8  # the power the detectable difference and the projections are stated at
ALPHA = 0.025  # one-sided, per row: the level of every row's test (l2g.report.claims)

_NORMAL = NormalDist()


def t_quantile(p: float, df: float) -> float:
    """The t distribution's p quantile (the normal's for df beyond 1e6)."""
    if df > 1e6:
        return _NORMAL.inv_cdf(p)
    from scipy.special import stdtrit

    return float(stdtrit(df, p))


@dataclass(frozen=True)
class PaperTest:
    """A test set of the paper: its meshes, objects (resting poses on YCB) and views each."""

    name: str
    meshes: float
    objects: float
    views: float
    note: str = ""

    def describe(self) -> str:
        what = f"{self.objects:.0f} objects x {self.views:.0f} views"
        if self.meshes != self.objects:
            what = f"{self.meshes:.0f} objects, {self.objects:.0f} poses x {self.views:.0f} views"
        return f"{self.name} ({what}{'; ' + self.note if self.note else ''})"


YCB_POSES_PER_OBJECT = 259 / 76  # YCB-76: "totaling 259 distinct grasping scenarios"
PAPER_TESTS = {
    # "an Extended Test Set of 5 different views per object" of the "30 object instances
    # for testing"; Fig. 4's studies are on it too
    "extended": PaperTest("ShapeNetSem-8 extended test set", 30, 30, 5),
    # "76 objects ... 259 distinct grasping scenarios, with point clouds generated from 10
    # arbitrary views"
    "YCB-76": PaperTest("YCB-76", 76, 259, 10),
    # 8 of those objects; the paper does not give their poses: YCB-76's mean is assumed
    "YCB-8": PaperTest(
        "YCB-8", 8, 8 * YCB_POSES_PER_OBJECT, 10, "poses assumed at YCB-76's mean, 3.4 an object"
    ),  # fmt: skip
}


@dataclass(frozen=True)
class Components:
    """Variances of a row's per-view difference: between meshes, between objects (within
    their mesh and category), between views (within an object); `bound`: the views could
    not be separated (no per-view values), so `objects` carries their share."""

    meshes: float
    objects: float
    views: float
    bound: bool = False

    def se(self, meshes: float, objects: float, views: float) -> float:
        return math.sqrt(self.meshes / meshes + self.objects / objects
                         + self.views / (objects * views))  # fmt: skip


def _pooled(values: Sequence[float], groups: Sequence[Hashable]) -> tuple[float, float]:
    """(pooled within-group variance, mean group size) of values by group; (0, 1) without
    a group of two."""
    by: dict[Hashable, list[float]] = {}
    for v, g in zip(values, groups, strict=True):
        by.setdefault(g, []).append(v)
    dof = sum(len(b) - 1 for b in by.values())
    if dof < 1:
        return 0.0, 1.0
    ss = sum(float(((np.asarray(b) - np.mean(b)) ** 2).sum()) for b in by.values())
    return ss / dof, len(values) / len(by)


def components(
    views: np.ndarray | None,
    object_means: np.ndarray,
    strata: Sequence[Hashable],
    meshes: Sequence[Hashable],
) -> Components:
    """The row's variance components from its per-view differences `views` (O, V), NaN
    where an object has fewer views (None: not in the metrics), its per-object differences
    and each object's stratum and mesh."""
    within, per_object = 0.0, 1.0
    bound = views is None
    if views is not None:
        sizes = np.isfinite(views).sum(1)
        dof = int((sizes - 1).clip(0).sum())
        if dof > 0:
            centred = views - np.nanmean(views, axis=1, keepdims=True)
            within = float(np.nansum(centred**2) / dof)
            per_object = float(len(sizes) / (1.0 / sizes.clip(1)).sum())  # harmonic mean
        object_means = np.nanmean(views, axis=1)
    groups = [(s, m) for s, m in zip(strata, meshes, strict=True)]
    between_objects, poses = _pooled(list(object_means), groups)
    objects = max(0.0, between_objects - within / per_object)
    means: dict[Hashable, list[float]] = {}
    for v, g in zip(object_means, groups, strict=True):
        means.setdefault(g, []).append(float(v))
    mesh_means = [float(np.mean(b)) for b in means.values()]
    mesh_strata = [g[0] for g in means]
    between_meshes, _ = _pooled(mesh_means, mesh_strata)
    mesh = 0.0
    if poses > 1.0:
        mesh = max(0.0, between_meshes - objects / poses - within / (poses * per_object))
    else:  # every mesh one object: the object spread is the mesh spread
        objects = max(0.0, between_meshes - within / per_object)
    return Components(mesh, objects, within, bound)


def power(effect: float, lo: float, hi: float, se: float, df: float) -> float:
    """The probability that a test of standard error `se` (df degrees of freedom) finds a
    true `effect` inside (lo, hi), each finite end tested one-sided at ALPHA."""
    if se <= 0:
        return 1.0 if lo < effect < hi else 0.0
    crit = t_quantile(1.0 - ALPHA, df)
    distances = [d for d, end in ((effect - lo, lo), (hi - effect, hi)) if math.isfinite(end)]
    found = [_NORMAL.cdf(d / se - crit) for d in distances]
    return max(0.0, sum(found) - (len(found) - 1))


def detectable(se: float, df: float, power_: float = POWER) -> float:
    """The smallest true distance from a row's bound that its test finds with probability
    `power_`: (t_(1 - ALPHA, df) + z_power) x se (2.80 se at large df)."""
    return float((t_quantile(1.0 - ALPHA, df) + _NORMAL.inv_cdf(power_)) * se)


def objects_to_decide(distance: float, se: float, objects: int, alpha: float = ALPHA) -> float:
    """The test objects at which a true effect `distance` from the verdict's bound is
    decided with probability POWER, the standard error shrinking as 1 / sqrt(objects):
    objects x ((z_(1 - alpha) + z_POWER) se / distance)^2; inf at distance 0. A projection
    from this test's spread, not a promise."""
    if distance <= 0:
        return math.inf
    z = _NORMAL.inv_cdf(1.0 - alpha) + _NORMAL.inv_cdf(POWER)
    return objects * (z * se / distance) ** 2
