"""Speed of the simulator and agreement of its fast mode with the faithful one.

bench_sim times trials on one core (per outcome class) and the wall time of the parallel
run; agreement labels a fixed stratified sample in both modes and compares. Both take the
jobs of l2g.data.sim.parallel: (urdf_path, centres (G,3), quats_wxyz (G,4)) per object.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from l2g.data.sim import COLLISION_GROUND, COLLISION_OBJECT, FALLEN, OUTCOME_NAMES, SUCCESS
from l2g.data.sim.parallel import Job, simulate_objects, worker_pool
from l2g.data.sim.trial import FastConfig, GraspSimulator

FULL = (SUCCESS, FALLEN)  # trials that closed on the object and lifted it
START = (COLLISION_GROUND, COLLISION_OBJECT)


def bench_sim(
    jobs: Sequence[Job], workers: int = 1, mode: str = "fast", fast: FastConfig | None = None
) -> dict:
    """Timings of `mode` on `jobs`: one core first, then `workers` processes.

    Returns trials, trials_per_s_per_core (one process, world building included),
    world_setup_s, ms_per_full_trial (closed and lifted: success or fallen),
    ms_per_start_collision, ms_by_outcome / steps_by_outcome / count_by_outcome,
    trials_per_s_all_workers and speedup (wall time of simulate_objects on a started pool:
    worlds built, processes started apart), pool_start_s (starting the processes), and
    agrees_with_serial (parallel outcomes == serial outcomes).
    """
    outcomes, seconds, steps = [], [], []
    setup = 0.0
    start = time.perf_counter()
    for urdf_path, centres, quats in jobs:
        t = time.perf_counter()
        sim = GraspSimulator(urdf_path, mode, fast=fast)
        setup += time.perf_counter() - t
        outcomes.append(sim.run(centres, quats))
        seconds.append(sim.trial_seconds)
        steps.append(sim.trial_steps)
        sim.close()
    serial_s = time.perf_counter() - start
    o, s, n = np.concatenate(outcomes), np.concatenate(seconds), np.concatenate(steps)
    start = time.perf_counter()
    if workers > 1:
        with worker_pool(workers) as pool:
            started_s = time.perf_counter() - start
            start = time.perf_counter()
            parallel = simulate_objects(jobs, mode=mode, fast=fast, pool=pool)
    else:
        started_s = 0.0
        parallel = simulate_objects(jobs, mode=mode, fast=fast)
    parallel_s = time.perf_counter() - start

    def ms(mask: np.ndarray) -> float | None:
        return float(s[mask].mean() * 1e3) if mask.any() else None

    present = [k for k in range(len(OUTCOME_NAMES)) if (o == k).any()]
    return {
        "mode": mode,
        "workers": workers,
        "trials": int(len(o)),
        "trials_per_s_per_core": len(o) / serial_s,
        "world_setup_s": setup,
        "ms_per_full_trial": ms(np.isin(o, FULL)),
        "ms_per_start_collision": ms(np.isin(o, START)),
        "ms_by_outcome": {OUTCOME_NAMES[k]: ms(o == k) for k in present},
        "steps_by_outcome": {OUTCOME_NAMES[k]: float(n[o == k].mean()) for k in present},
        "count_by_outcome": {OUTCOME_NAMES[k]: int((o == k).sum()) for k in present},
        "trials_per_s_all_workers": len(o) / parallel_s,
        "speedup": serial_s / parallel_s,
        "pool_start_s": started_s,
        "agrees_with_serial": bool(np.array_equal(np.concatenate(parallel), o)),
    }


def stratified_sample(classes: np.ndarray, size: int, seed: int) -> np.ndarray:
    """Sorted indices of a sample of `size` spread as evenly as possible over the classes.

    Each class gets an equal share, capped by its size; what a small class cannot use goes
    to the others. The same (classes, size, seed) always gives the same sample.
    """
    rng = np.random.default_rng(seed)
    members = {k: rng.permutation(np.flatnonzero(classes == k)) for k in np.unique(classes)}
    quota = dict.fromkeys(members, 0)
    left = min(size, len(classes))
    while left > 0:
        open_ = [k for k in members if quota[k] < len(members[k])]
        share = max(left // len(open_), 1)
        for k in open_:
            extra = min(share, len(members[k]) - quota[k], left)
            quota[k] += extra
            left -= extra
            if left == 0:
                break
    return np.sort(np.concatenate([members[k][: quota[k]] for k in members]))


def agreement(
    jobs: Sequence[Job],
    sample_size: int = 3000,
    seed: int = 0,
    workers: int = 1,
    fast: FastConfig | None = None,
) -> dict:
    """Fast against faithful on a sample stratified by the fast outcome class.

    Every candidate is labelled fast; `sample_size` of them (stratified_sample) are labelled
    faithful too. Returns, with rows = fast outcome and columns = faithful outcome:
    - agreement: the fraction of the sample with equal labels, and
      agreement_population: the same reweighted to the class sizes of all candidates;
    - per_class: per fast outcome class, its population and sample size and agreement;
    - closing_stage: the same two figures over the candidates with no start collision
      (fast outcome), and start_collision for the others;
    - success_label: agreement on success vs not, reweighted (the label training uses);
    - confusion: a 7 x 7 count matrix on the sample, and outcome_names for its axes.
    """
    fast_all = np.concatenate(simulate_objects(jobs, workers=workers, mode="fast", fast=fast))
    offsets = np.cumsum([0] + [len(c) for _, c, _ in jobs])
    sample = stratified_sample(fast_all, sample_size, seed)
    sub_jobs, owners = [], []
    for j, (urdf_path, centres, quats) in enumerate(jobs):
        local = sample[(sample >= offsets[j]) & (sample < offsets[j + 1])] - offsets[j]
        if len(local):
            sub_jobs.append((urdf_path, np.asarray(centres)[local], np.asarray(quats)[local]))
            owners.append(local + offsets[j])
    faithful = np.concatenate(simulate_objects(sub_jobs, workers=workers, mode="faithful"))
    fast_s = fast_all[np.concatenate(owners)]
    same = fast_s == faithful
    weight = {k: (fast_all == k).sum() / max((fast_s == k).sum(), 1) for k in np.unique(fast_s)}
    w = np.array([weight[k] for k in fast_s])

    def rates(mask: np.ndarray) -> dict:
        if not mask.any():
            return {"n_sample": 0, "agreement": None, "agreement_population": None}
        return {
            "n_sample": int(mask.sum()),
            "agreement": float(same[mask].mean()),
            "agreement_population": float(np.average(same[mask], weights=w[mask])),
        }

    n = len(OUTCOME_NAMES)
    confusion = np.zeros((n, n), dtype=np.int64)
    np.add.at(confusion, (fast_s, faithful), 1)
    closing = ~np.isin(fast_s, START)
    success = (fast_s == SUCCESS) == (faithful == SUCCESS)
    return {
        "candidates": int(len(fast_all)),
        "sample": int(len(fast_s)),
        "seed": seed,
        "agreement": float(same.mean()),
        "agreement_population": float(np.average(same, weights=w)),
        "per_class": {
            OUTCOME_NAMES[k]: {"n_population": int((fast_all == k).sum()), **rates(fast_s == k)}
            for k in np.unique(fast_s)
        },
        "closing_stage": rates(closing),
        "start_collision": rates(~closing),
        "success_label": float(np.average(success, weights=w)),
        "confusion": confusion.tolist(),
        "outcome_names": list(OUTCOME_NAMES),
    }
