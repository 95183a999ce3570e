"""The ray backend (l2g/workers/ray_backend.py) on a real local Ray of 2 CPUs, started once for the
module: the same object, view and grasp files and the same simulated outcomes as the local
pool, a task that fails once or loses its worker is retried, a task's own error comes back as
itself, and a clear error when ray is not installed."""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from l2g.config import AnnotateConfig, ConfigError, RenderConfig, SyntheticObjectsConfig
from l2g.data.dataset import DataSet, read_npz
from l2g.data.sim.parallel import simulate_objects
from l2g.params import config_from_dict, default_params
from l2g.pipeline.data import annotate_set, render_set
from l2g.pipeline.objects import build_synthetic
from l2g.workers.pool import run_all, simulation_pool, use_backend
from l2g.workers.ray_backend import BackendError

ROOT = Path(__file__).resolve().parents[1]
OBJECTS = SyntheticObjectsConfig(categories=("cuboid", "mug"), train=1, val=0, test=1)
RENDER = RenderConfig(views=2, width=64, height=48)
ANNOTATE = AnnotateConfig(candidates=180)


@pytest.fixture(scope="module")
def ray_cluster():
    """A new local Ray (never another process's), with this module's functions shipped to
    its workers by value (they cannot import the test module)."""
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level=logging.WARNING)
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield ray
    ray.shutdown()


@pytest.fixture
def on_ray(ray_cluster):
    use_backend("ray")
    yield ray_cluster
    use_backend("local")


def make_set(root: Path) -> list[dict]:
    """Four small procedural objects, rendered and annotated; the three stages' reports."""
    return [
        build_synthetic(OBJECTS, root, 2, progress=False),
        render_set(RENDER, root, 2, progress=False),
        annotate_set(ANNOTATE, root, 2, progress=False),
    ]


@pytest.fixture(scope="module")
def local_set(tmp_path_factory) -> tuple[Path, list[dict]]:
    """The set as the local pool makes it, and its reports."""
    root = tmp_path_factory.mktemp("local") / "synthetic"
    return root, make_set(root)


def untimed(report: dict) -> dict:
    timed = ("ms_", "seconds", "per_s")
    return {k: v for k, v in report.items() if not any(t in k for t in timed)}


def same_files(a: Path, b: Path, folder: str) -> None:
    names = sorted(p.name for p in (a / folder).iterdir())
    assert names and names == sorted(p.name for p in (b / folder).iterdir())
    for name in names:
        assert (a / folder / name).read_bytes() == (b / folder / name).read_bytes(), name


def test_objects_views_and_grasps_are_the_local_pools_bytes(local_set, on_ray, tmp_path):
    local, local_reports = local_set
    ours = tmp_path / "synthetic"
    reports = make_set(ours)
    for folder in ("meshes", "collision", "urdf", "meta", "views", "grasps"):
        same_files(local, ours, folder)
    assert (local / "manifest.json").read_bytes() == (ours / "manifest.json").read_bytes()
    for a, b in zip(local_reports, reports, strict=True):
        assert untimed(a) == untimed(b)


def test_simulation_on_actors_equals_one_process(local_set, on_ray):
    ds = DataSet(local_set[0])
    jobs = []
    for obj in ds.objects()[:3]:
        grasps = read_npz(ds.grasps(obj["id"]), ("centres", "quats_wxyz"))
        jobs.append((ds.urdf(obj["id"]), grasps["centres"][:60], grasps["quats_wxyz"][:60]))
    serial = simulate_objects(jobs, workers=1)
    with simulation_pool(2) as pool:
        assert pool is not None
        chunked = simulate_objects(jobs, chunk_size=7, pool=pool)
        again = simulate_objects(jobs, chunk_size=13, pool=pool)  # worlds kept from the first
    for s, c, a in zip(serial, chunked, again, strict=True):
        np.testing.assert_array_equal(s, c)
        np.testing.assert_array_equal(s, a)


def fails_once(task: tuple[str, str]) -> str:
    folder, key = task
    marker = Path(folder) / f"{key}.failed"
    if not marker.exists():
        marker.write_text("")
        raise OSError(f"{key}: a passing failure")
    return key.upper()


def dies_once(task: tuple[str, str]) -> str:
    folder, key = task
    marker = Path(folder) / f"{key}.died"
    if not marker.exists():
        marker.write_text("")
        os._exit(1)  # the worker process is gone, as on a lost node
    return key.upper()


def always_fails(key: str) -> str:
    raise ValueError(f"{key}: not an object")


def test_a_failed_or_lost_task_is_retried(on_ray, tmp_path):
    keys = ["a", "b", "c"]
    assert run_all(fails_once, [(str(tmp_path), k) for k in keys], 2) == ["A", "B", "C"]
    assert run_all(dies_once, [(str(tmp_path), k) for k in keys], 2) == ["A", "B", "C"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        f"{k}.{what}" for k in keys for what in ("failed", "died")
    )


def test_a_tasks_own_error_comes_back_as_itself(on_ray):
    with pytest.raises(ValueError, match="b: not an object"):
        run_all(always_fails, ["b"], 2)


def test_no_ray_installed_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    use_backend("ray")
    try:
        with pytest.raises(BackendError, match=r"pip install 'l2g-exp\[dist\]'"):
            run_all(str, [1, 2], 2)
    finally:
        use_backend("local")
    assert run_all(str, [1, 2], 1) == ["1", "2"]  # the local backend needs no ray


def test_the_backend_is_a_checked_key_no_stage_depends_on():
    params = default_params()
    assert params["workers"] == {"backend": "local"}
    params["workers"]["backend"] = "dask"
    with pytest.raises(ConfigError, match="workers.backend"):
        config_from_dict(params)
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    listed = [
        (name, key)
        for name, stage in stages.items()
        for key in (stage.get("do", stage).get("params") or [])
        if str(key).split(".")[0] == "workers"
    ]
    assert listed == []
