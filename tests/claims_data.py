"""Hand-made metrics files of the evaluation's shape for the claims' tests: per test object
its category and mesh, per view its values (a view without a grasp counted as zero), the
object's means counted as zero and the authors' left-out means."""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

KS = (10, 30, 50, 100)
SYNTHETIC_OBJECTS = [f"c{c}-{i:03d}" for c in range(8) for i in range(4)]  # 8 categories x 4
EXTERNAL_OBJECTS = [f"m{j:02d}-p{p}" for j in range(20) for p in range(2)]  # 20 meshes x 2


def entry(views: list[float | None] | dict[int, list[float | None]]) -> dict:
    """A per-object entry from its per-view simulation success at every k (a list) or per k
    ({k: list}); None: no grasp in that view. Coverage is half the success, view by view."""
    per_k = views if isinstance(views, dict) else dict.fromkeys(KS, views)
    first = per_k[KS[0]]
    out: dict = {"views": len(first), "view_ids": list(range(len(first))),
                 "views_without_grasps": sum(v is None for v in first)}  # fmt: skip
    for block, scale in (("sim_success", 1.0), ("coverage", 0.5)):
        out[block], out.setdefault("counted_as_zero", {})[block] = {}, {}
        out.setdefault("per_view", {})[block] = {}
        for k in KS:
            zero = [0.0 if v is None else scale * float(v) for v in per_k[k]]
            kept = [scale * float(v) for v in per_k[k] if v is not None]
            out[block][str(k)] = sum(kept) / len(kept) if kept else None
            out["counted_as_zero"][block][str(k)] = sum(zero) / len(zero)
            out["per_view"][block][str(k)] = zero
    return out


def metrics(
    model: str,
    objects: dict[str, dict],
    test_set: str = "synthetic-test",
    seed: int = 0,
    variant: str = "full",
    fraction: float = 1.0,
    **study,
) -> dict:
    """A metrics JSON: `objects` {id: entry}; category and mesh from the id ("c3-001":
    category c3, its own mesh; "m04-p1": mesh m04)."""
    for obj, e in objects.items():
        head = obj.split("-")[0]
        e["category"] = head if test_set == "synthetic-test" else "blob"
        e["mesh"] = head if test_set == "external" else obj
    return {"model": model, "test_set": test_set, "seed": seed, "variant": variant,
            "fraction": fraction, "objects": objects, "commit": "abc1234", **study}  # fmt: skip


def shifted(
    base: dict[str, float],
    effect: float | Callable[[int], float],
    noise: float = 0.0,
    seed: int = 0,
    abstain: Iterable[str] = (),
    test_set: str = "synthetic-test",
) -> dict[str, dict]:
    """Entries of two views each: base[obj] + effect(k) (effect: a number, or per k) +-
    noise (view 0 above, view 1 below by a drawn amount); `abstain`: objects where both
    views have no grasp."""
    rng = np.random.default_rng(seed)
    abstain = set(abstain)
    shifts = {k: effect(k) if callable(effect) else effect for k in KS}
    out = {}
    for obj, value in base.items():
        if obj in abstain:
            out[obj] = entry([None, None])
            continue
        d = np.abs(rng.normal(0, noise, len(KS))) if noise else np.zeros(len(KS))
        out[obj] = entry({k: [value + shifts[k] + d[i], value + shifts[k] - d[i]]
                          for i, k in enumerate(KS)})  # fmt: skip
    return out


def base_values(objects: list[str], seed: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    return {o: float(v) for o, v in zip(objects, rng.uniform(0.3, 0.6, len(objects)), strict=True)}


MAIN = ("l2g", "l2g_deco", "gpnet", "gpnet_deco")
REFERENCE = {"m": 50, "nn": 10, "steps": 300}


def universe(
    effect: Callable[[str, int], float] | None = None, noise: float = 0.003, abstain: bool = True
) -> list:
    """Every run a claim of PAPER_CLAIMS reads, on 32 procedural objects (8 categories) and
    40 external poses (20 meshes): base values + effect(run key, k) + noise (run keys:
    "l2g@synthetic-test", "l2g.ref", "l2g.m25", "l2g.fps", "gpnet.f0.25" ...); GPNet
    abstains on nothing, L2G (with `abstain`) on two objects of each set (their views counted
    as zero)."""
    effect = effect or (lambda key, k: 0.0)
    runs = []
    sets = (("synthetic-test", SYNTHETIC_OBJECTS), ("external", EXTERNAL_OBJECTS))
    for s, (test_set, objects) in enumerate(sets):
        base = base_values(objects, s)
        for i, model in enumerate(MAIN):
            none = objects[:2] if model == "l2g" and abstain else ()
            values = shifted(base, lambda k, m=model, t=test_set: effect(f"{m}@{t}", k), noise,
                             seed=10 * s + i, abstain=none, test_set=test_set)  # fmt: skip
            runs.append(metrics(model, values, test_set, m=50, nn=10))
    base = base_values(SYNTHETIC_OBJECTS, 0)
    study_runs = []
    for model in ("l2g", "l2g_deco"):
        study_runs.append((f"{model}.ref", model, "full", 1.0, "reference", REFERENCE))
        for m in (25, 100):
            study_runs.append((f"{model}.m{m}", model, "full", 1.0, "robustness",
                               {**REFERENCE, "m": m}))  # fmt: skip
        for nn in (5, 20):
            study_runs.append((f"{model}.nn{nn}", model, "full", 1.0, "robustness",
                               {**REFERENCE, "nn": nn}))  # fmt: skip
    for variant in ("fps", "no_proj", "no_sample"):
        study_runs.append((f"l2g.{variant}", "l2g", variant, 1.0, "ablation", REFERENCE))
    for model in MAIN:
        for f in (0.25, 0.5):
            study_runs.append((f"{model}.f{f}", model, "full", f, "fractions", REFERENCE))
    for i, (key, model, variant, fraction, study, fields) in enumerate(study_runs):
        values = shifted(base, lambda k, key=key: effect(key, k), noise, seed=100 + i)
        runs.append(metrics(model, values, variant=variant, fraction=fraction, study=study,
                            **fields))  # fmt: skip
    return runs
