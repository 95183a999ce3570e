"""Worker processes for per-object work (objects, rendering, annotation) and the evaluation's
simulation, on this machine's process pool or on Ray (the `workers.backend` key).

Results come back in input order and never depend on the number of workers nor on the
backend: each task derives its randomness from its own key (see `object_rng`), not from a
shared stream. That is also why no DVC stage lists `workers` among its params.
"""

from __future__ import annotations

import contextlib
import hashlib
import multiprocessing as mp
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

import numpy as np
from tqdm import tqdm

T = TypeVar("T")
R = TypeVar("R")

BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class WorkersConfig:
    """Where the per-object work runs: "local", a pool of this machine's processes, or
    "ray", a Ray cluster ($RAY_ADDRESS, else a local Ray on the workers count of CPUs;
    l2g.workers.ray_backend). It lives beside the pool that reads it; l2g.config.Config holds it."""

    backend: Literal["local", "ray"] = "local"


_backend = "local"  # this process's backend, set once by the entry points (use_backend)


def use_backend(name: str) -> None:
    """Run this process's per-object work on `name` ("local" or "ray"): the stage entry
    points and the CLI call it with the profile's workers.backend."""
    global _backend
    if name not in BACKENDS:
        raise ValueError(f"workers.backend must be one of {BACKENDS}, got {name!r}")
    _backend = name


def backend() -> str:
    return _backend


def default_workers() -> int:
    """Worker processes: $L2G_WORKERS, else one per core. Results do not depend on it."""
    value = os.environ.get("L2G_WORKERS")
    if value:
        if not value.isdigit() or int(value) < 1:
            raise ValueError(f"L2G_WORKERS must be a positive integer, got {value!r}")
        return int(value)
    return os.cpu_count() or 1


def object_rng(seed: int, key: str) -> np.random.Generator:
    """A generator for one object, from the stage seed and the object's id only."""
    digest = int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "little")
    return np.random.default_rng([seed, digest])


def imap(
    fn: Callable[[T], R],
    items: Iterable[T],
    workers: int,
    desc: str | None = None,
    progress: bool = True,
) -> Iterator[R]:
    """Apply `fn` to each item in `workers` processes (spawned: pybullet and fork don't
    mix), or as Ray tasks when the backend is ray, yielding results in input order, with a
    progress bar on stderr."""
    items = list(items)
    bar = tqdm(total=len(items), desc=desc, disable=not progress or not items, leave=False)
    try:
        if _backend == "ray" and items:  # no items: no cluster to start or join
            from l2g.workers.ray_backend import imap as ray_imap

            for result in ray_imap(fn, items, workers, bar.update):
                yield result
            return
        if workers <= 1 or len(items) <= 1:
            for item in items:
                yield fn(item)
                bar.update()
            return
        ctx = mp.get_context("spawn")
        with ctx.Pool(min(workers, len(items))) as pool:
            for result in pool.imap(fn, items, chunksize=1):
                yield result
                bar.update()
    finally:
        bar.close()


def run_all(fn: Callable[[T], R], items: Iterable[T], workers: int, **kw: Any) -> list[R]:
    return list(imap(fn, items, workers, **kw))


@contextlib.contextmanager
def simulation_pool(workers: int) -> Iterator[Any]:
    """The `pool` for l2g.data.sim.parallel.simulate_objects: None on the local backend (it starts
    its own process pool of `workers`), Ray actors that keep their worlds between chunks on
    the ray backend (stopped on exit)."""
    if _backend != "ray":
        yield None
        return
    from l2g.workers.ray_backend import SimulationPool

    pool = SimulationPool(workers)
    try:
        yield pool
    finally:
        pool.close()
