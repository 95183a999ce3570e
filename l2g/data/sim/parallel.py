"""Grasp trials of many objects in worker processes.

Each job (one object's URDF and its candidates) is cut into chunks of candidates; worker
processes run chunks on one persistent world per object (l2g.data.sim.trial.GraspSimulator),
so a worker builds an object's world once however many of its chunks it runs. Trials are
independent (the world is restored before each), so the outcomes do not depend on the
number of workers nor on the chunking.

Workers are started with "spawn" (default) or "forkserver", never "fork" (worker_pool).
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from multiprocessing.pool import Pool

import numpy as np
from tqdm import tqdm

from l2g.data.sim.gripper import gripper_urdf_path
from l2g.data.sim.trial import MODES, FastConfig, GraspSimulator

Job = tuple[str | os.PathLike, np.ndarray, np.ndarray]  # (urdf_path, centres, quats_wxyz)

CONTEXTS = ("spawn", "forkserver")
WORLDS_PER_WORKER = 4  # persistent worlds a worker keeps (least recently used dropped)

_worlds: OrderedDict[tuple, GraspSimulator] = OrderedDict()


def _simulator(urdf_path: str, mode: str, fast: FastConfig | None) -> GraspSimulator:
    """This process's world for an object (built on first use, kept for its next chunks)."""
    key = (urdf_path, mode, fast)
    sim = _worlds.pop(key, None)
    if sim is None:
        sim = GraspSimulator(urdf_path, mode, fast=fast)
    _worlds[key] = sim
    while len(_worlds) > WORLDS_PER_WORKER:
        _worlds.popitem(last=False)[1].close()
    return sim


def _run_chunk(task: tuple) -> tuple[int, int, np.ndarray]:
    job, start, urdf_path, mode, fast, centres, quats = task
    return job, start, _simulator(urdf_path, mode, fast).run(centres, quats)


def _tasks(
    jobs: Sequence[Job], mode: str, fast: FastConfig | None, chunk_size: int
) -> Iterator[tuple]:
    for j, (urdf_path, centres, quats) in enumerate(jobs):
        for start in range(0, len(centres), chunk_size):
            yield (
                j,
                start,
                str(urdf_path),
                mode,
                fast,
                centres[start : start + chunk_size],
                quats[start : start + chunk_size],
            )


def simulate_objects(
    jobs: Sequence[Job],
    workers: int = 1,
    mode: str = "fast",
    progress: bool = False,
    chunk_size: int = 256,
    fast: FastConfig | None = None,
    context: str = "spawn",
    pool: Pool | None = None,
) -> list[np.ndarray]:
    """Outcomes of every job's candidates: a list of (G_j,) int8 arrays, in job order.

    jobs: (urdf_path, centres (G_j,3), quats_wxyz (G_j,4)) per object.
    workers: worker processes; 1 runs in this process (same chunks, same results).
    mode: "fast" or "faithful" (l2g.data.sim.trial).
    progress: a tqdm bar over candidates.
    chunk_size: candidates per task; smaller balances better, larger amortises more.
    fast: the fast mode's knobs (FastConfig defaults when None).
    context: the multiprocessing start method, "spawn" or "forkserver".
    pool: a running worker_pool to use instead of starting one (workers, context ignored);
        its workers keep their worlds between calls, keyed by URDF path: do not rewrite a
        URDF while a pool that simulated it is in use.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if workers < 1 or chunk_size < 1:
        raise ValueError(f"workers and chunk_size must be >= 1, got {workers}, {chunk_size}")
    jobs = [
        (
            str(u),
            np.asarray(c, dtype=np.float64).reshape(-1, 3),
            np.asarray(q, dtype=np.float64).reshape(-1, 4),
        )
        for u, c, q in jobs
    ]
    for u, c, q in jobs:
        if len(c) != len(q):
            raise ValueError(f"{u}: {len(c)} centres but {len(q)} quaternions")
        if not os.path.isfile(u):
            raise FileNotFoundError(f"object URDF {u} does not exist")
    results = [np.zeros(len(c), dtype=np.int8) for _, c, _ in jobs]
    total = sum(len(c) for _, c, _ in jobs)
    tasks = _tasks(jobs, mode, fast, chunk_size)
    with tqdm(total=total, unit="grasp", disable=not progress, desc=f"sim ({mode})") as bar:
        if pool is not None:
            _collect(pool.imap_unordered(_run_chunk, tasks), results, bar)
        elif workers > 1:
            with worker_pool(workers, context) as own:
                _collect(own.imap_unordered(_run_chunk, tasks), results, bar)
        else:
            try:
                _collect(map(_run_chunk, tasks), results, bar)
            finally:
                _close_worlds()
    return results


def _collect(done: Iterator[tuple], results: list[np.ndarray], bar: tqdm) -> None:
    for j, start, outcomes in done:
        results[j][start : start + len(outcomes)] = outcomes
        bar.update(len(outcomes))


def worker_pool(workers: int, context: str = "spawn") -> Pool:
    """A pool of `workers` simulation processes, started and ready (imports done).

    context: "spawn" or "forkserver"; "fork" is refused: a forked child would inherit the
    parent's pybullet clients, and pybullet's physics servers are not documented fork-safe.
    """
    if context not in CONTEXTS:
        raise ValueError(
            f"context must be one of {CONTEXTS} (pybullet is not fork-safe), got {context!r}"
        )
    pool = mp.get_context(context).Pool(workers)
    pool.map(_ready, range(workers), chunksize=1)
    return pool


def _ready(_: int) -> None:
    """Make sure a worker has imported pybullet and written the gripper URDF."""
    gripper_urdf_path()


def _close_worlds() -> None:
    while _worlds:
        _worlds.popitem()[1].close()
