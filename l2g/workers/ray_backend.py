"""The ray backend of l2g.workers.pool (workers.backend: ray): the per-object tasks (objects,
render, annotate) and the evaluation's simulation chunks on a Ray cluster.

Ray is imported only here and only when the backend is ray (the optional extra `dist`). It
is started once per process: the cluster at $RAY_ADDRESS (Ray's own variable; `l2g-exp
--ray-address` sets it), else a local Ray with the workers count of CPUs. Every task runs in
the caller's working folder, so that relative data paths mean the same on every node: the
nodes of a cluster need the repository at the same path (a shared file system) and l2g-exp
installed from the same commit.

A task that raises, or whose worker dies, is retried (RETRIES times); the per-object files
already written stay written (each task writes its object's files atomically). Results are
the local pool's: the same function on the same items, gathered in input order.

The simulation keeps l2g/data/sim as it is: simulate_objects takes a pool, and SimulationPool is
one (its `imap_unordered`), so the simulator's code, which the annotation files' hash
covers (l2g.pipeline.common.STAGE_CODE), is the same on both backends.
"""

from __future__ import annotations

import logging
import os
import platform
from collections.abc import Callable, Iterable, Iterator
from types import ModuleType
from typing import Any

RETRIES = 3  # retries of a task that raised or lost its worker, before its error is raised


class BackendError(RuntimeError):
    """The ray backend cannot run: ray is not installed, or no Ray cluster at $RAY_ADDRESS."""


def require_ray() -> ModuleType:
    """The ray module, or an error that says how to install it."""
    try:
        import ray
    except ImportError:
        raise BackendError(
            "workers.backend is ray, but ray is not installed: pip install 'l2g-exp[dist]' "
            "(or set workers.backend: local in the profile)"
        ) from None
    return ray


def connect(workers: int) -> ModuleType:
    """Ray, joined or started on first use in this process: the cluster at $RAY_ADDRESS,
    else a new local Ray with `workers` CPUs (never another process's local Ray)."""
    ray = require_ray()
    if ray.is_initialized():
        return ray
    address = os.environ.get("RAY_ADDRESS")
    quiet = {"logging_level": logging.WARNING, "include_dashboard": False}
    try:
        if address:
            ray.init(address=address, **quiet)
        else:
            ray.init(address="local", num_cpus=max(1, workers), **quiet)
    except ConnectionError as err:
        raise BackendError(
            f"RAY_ADDRESS={address}: no Ray cluster to join ({err}); start one there "
            "(`ray start --head`) or unset RAY_ADDRESS for a local Ray"
        ) from None
    return ray


def _call(folder: str, fn: Callable[[Any], Any], item: Any) -> Any:
    """fn(item) in the caller's working folder (a worker on another node starts elsewhere)."""
    if os.getcwd() != folder:
        if not os.path.isdir(folder):
            raise BackendError(
                f"{folder}: no such folder on the Ray node {platform.node()}; every node "
                "needs the repository (and its data) at the same path"
            )
        os.chdir(folder)
    return fn(item)


def _get(ray: ModuleType, ref: Any) -> Any:
    """A task's result; a task's own error raised as itself (as the local pool raises it),
    Ray's report with the remote traceback as its cause."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as err:
        if isinstance(err.cause, BaseException):
            raise err.cause from err
        raise


def imap(
    fn: Callable[[Any], Any], items: list, workers: int, completed: Callable[[], Any]
) -> Iterator[Any]:
    """fn over `items` as Ray tasks (one CPU each), results in input order; `completed()`
    is called as each task finishes, in the order they finish (a progress bar's update).
    On an error or an early stop the tasks not yet finished are cancelled."""
    ray = connect(workers)
    task = ray.remote(num_cpus=1, max_retries=RETRIES, retry_exceptions=True)(_call)
    folder = os.getcwd()
    refs = [task.remote(folder, fn, item) for item in items]
    position = {ref: i for i, ref in enumerate(refs)}
    finished: dict[int, Any] = {}
    pending, next_out = list(refs), 0
    try:
        while next_out < len(refs):
            if next_out not in finished:
                [ref], pending = ray.wait(pending, num_returns=1)
                finished[position[ref]] = _get(ray, ref)
                completed()
                continue
            yield finished.pop(next_out)
            next_out += 1
    finally:
        for ref in pending:
            ray.cancel(ref)


class _Runner:
    """A Ray actor: one process whose module state lives between its calls (the worlds
    l2g.data.sim.parallel keeps per object)."""

    def run(self, folder: str, fn: Callable[[Any], Any], task: Any) -> Any:
        return _call(folder, fn, task)


class SimulationPool:
    """simulate_objects' pool on Ray: one actor per CPU of the cluster, each a simulation
    process that keeps its pybullet worlds between the chunks it runs, handed the next
    chunk whenever it finishes one. An actor that dies is restarted (its worlds rebuilt on
    demand: the outcomes do not depend on which process runs a chunk) and its chunk rerun."""

    def __init__(self, workers: int) -> None:
        self._ray = connect(workers)
        actor = self._ray.remote(num_cpus=1, max_restarts=RETRIES, max_task_retries=RETRIES)(
            _Runner
        )
        cpus = int(self._ray.cluster_resources().get("CPU", workers))
        self._actors = [actor.remote() for _ in range(max(1, cpus))]
        self._folder = os.getcwd()

    def imap_unordered(self, fn: Callable[[Any], Any], tasks: Iterable[Any]) -> Iterator[Any]:
        """fn(task) for each task on the actors, results as they complete (what
        simulate_objects uses of multiprocessing's Pool)."""
        tasks = iter(tasks)
        running: dict[Any, Any] = {}  # the chunk in flight -> its actor

        def feed(actor: Any) -> None:
            task = next(tasks, None)  # a chunk is a tuple, never None
            if task is not None:
                run = actor.run.options(retry_exceptions=True)
                running[run.remote(self._folder, fn, task)] = actor

        for actor in self._actors:
            feed(actor)
        try:
            while running:
                [ref], _ = self._ray.wait(list(running), num_returns=1)
                actor = running.pop(ref)
                result = _get(self._ray, ref)
                feed(actor)
                yield result
        finally:
            for ref in running:
                self._ray.cancel(ref)

    def close(self) -> None:
        for actor in self._actors:
            self._ray.kill(actor)
        self._actors = []
