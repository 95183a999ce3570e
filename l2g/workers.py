"""Worker processes for per-object work (objects, rendering, annotation).

Results come back in input order and never depend on the number of workers: each task
derives its randomness from its own key (see `object_rng`), not from a shared stream.
"""

from __future__ import annotations

import hashlib
import multiprocessing as mp
import os
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

import numpy as np
from tqdm import tqdm

T = TypeVar("T")
R = TypeVar("R")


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
    mix), yielding results in input order, with a progress bar on stderr."""
    items = list(items)
    bar = tqdm(total=len(items), desc=desc, disable=not progress or not items, leave=False)
    try:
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
