"""Bad input, generated: whatever a careless user or an attacker hands the suite (a params
overlay, a point cloud, a mesh, a set's name), the answer is a clear error of the kind the
CLI prints as one line, or a result that passes the checks; never another exception, never
a silently wrong result (hypothesis draws the inputs)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
import typer
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from l2g.cli.data import RESERVED_FOLDERS, SET_NAME, check_new_set_name
from l2g.config import ConfigError
from l2g.data.cloud_io import CloudError, check_cloud, check_surface
from l2g.data.objects.checks import MeshError
from l2g.data.objects.importer import load_user_mesh
from l2g.params import load_config

ROOT = Path(__file__).resolve().parents[1]
FEW = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# numeric keys whose valid values are positive (a size, a count, a rate, a step); each is
# refused at 0, below it, NaN and infinite, by the section's range check
POSITIVE_KEYS = (
    ("render", "width"), ("render", "views"), ("annotate", "candidates"),
    ("model", "points"), ("train", "steps"), ("train", "batch_size"), ("train", "lr"),
    ("train", "log_every"), ("train", "checkpoint_every"), ("evaluate", "max_width"),
    ("pretrain", "steps"), ("studies", "steps"),
)  # fmt: skip
NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10**12), max_value=10**12),
)


MINE = {
    "profile": "mine",
    "paths": {"data": "data/profiles/mine", "reports": "reports/profiles/mine"},
}


def _overlay(tmp_path: Path, section: str, key: str, value: object) -> Path:
    """A profile of its own (the name `default` is params.yaml's) setting one key."""
    path = tmp_path / "overlay.yaml"
    path.write_text(yaml.safe_dump({**MINE, section: {key: value}}))
    return path


@FEW
@given(key=st.sampled_from(POSITIVE_KEYS), value=NUMBERS)
def test_a_number_in_params_is_accepted_in_range_or_refused_naming_its_key(
    tmp_path_factory: pytest.TempPathFactory, key: tuple[str, str], value: float
) -> None:
    section, name = key
    overlay = _overlay(tmp_path_factory.mktemp("p"), section, name, value)
    try:
        cfg = load_config(ROOT / "params.yaml", overlay)
    except ConfigError as err:
        assert name in str(err)
        return
    got = getattr(getattr(cfg, section), name)
    assert math.isfinite(float(value)) and got == value and got > 0


@FEW
@given(
    key=st.sampled_from(POSITIVE_KEYS),
    value=st.one_of(st.text(max_size=8), st.lists(st.integers(), max_size=3), st.none()),
)
def test_a_value_of_the_wrong_type_is_refused_naming_its_key(
    tmp_path_factory: pytest.TempPathFactory, key: tuple[str, str], value: object
) -> None:
    section, name = key
    overlay = _overlay(tmp_path_factory.mktemp("p"), section, name, value)
    with pytest.raises(ConfigError, match=name):
        load_config(ROOT / "params.yaml", overlay)


CLOUDS = hnp.arrays(
    dtype=st.sampled_from([np.float64, np.float32]),
    shape=st.one_of(
        st.tuples(st.integers(0, 300), st.just(3)),
        hnp.array_shapes(min_dims=1, max_dims=3, max_side=8),
    ),
    elements=st.one_of(st.floats(-1e3, 1e3, width=32), st.sampled_from([np.nan, np.inf, -np.inf])),
)


@FEW
@given(points=CLOUDS)
def test_a_cloud_is_refused_with_a_reason_or_has_a_surface(points: np.ndarray) -> None:
    try:
        cloud = check_cloud(points, "cloud.npy", min_points=1)
        check_surface(cloud, "cloud.npy")
    except CloudError as err:
        assert str(err).startswith("cloud.npy: ")
        return
    assert cloud.shape[1] == 3 and np.isfinite(cloud).all()
    distinct = np.unique(np.round(cloud, 6), axis=0)
    spread = np.linalg.svd(distinct - distinct.mean(axis=0), compute_uv=False)
    assert len(distinct) >= 32 and spread[1] / np.sqrt(len(distinct)) >= 0.002


@FEW
@given(
    start=hnp.arrays(np.float64, 3, elements=st.floats(-1, 1)),
    direction=hnp.arrays(np.float64, 3, elements=st.floats(-1, 1)),
    n=st.integers(1, 500),
    jitter=st.floats(0, 1e-4),
)
def test_a_point_or_a_line_is_refused(
    start: np.ndarray, direction: np.ndarray, n: int, jitter: float
) -> None:
    t = np.linspace(0, 1, n)[:, None]
    noise = np.random.default_rng(n).normal(scale=jitter, size=(n, 3))
    with pytest.raises(CloudError, match="cloud.ply"):
        check_surface(start + t * direction + noise, "cloud.ply")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    vertices=hnp.arrays(
        np.float64,
        st.tuples(st.integers(0, 12), st.just(3)),
        elements=st.one_of(st.floats(-0.2, 0.2), st.sampled_from([np.nan, np.inf])),
    ),
    faces=hnp.arrays(
        np.int64, st.tuples(st.integers(0, 16), st.just(3)), elements=st.integers(0, 11)
    ),
)
def test_a_mesh_file_is_refused_naming_it_or_loads_checked(
    tmp_path_factory: pytest.TempPathFactory, vertices: np.ndarray, faces: np.ndarray
) -> None:
    path = tmp_path_factory.mktemp("m") / "mesh.obj"
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in vertices.tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces.tolist()]
    path.write_text("\n".join(lines) + "\n")
    try:
        mesh = load_user_mesh(path, require_watertight=True)
    except MeshError as err:
        assert str(path) in str(err)
        return
    assert isinstance(mesh, trimesh.Trimesh) and mesh.is_watertight
    assert np.isfinite(mesh.vertices).all() and mesh.volume > 0  # turned outward if need be


@FEW
@given(name=st.text(max_size=24))
def test_a_new_sets_name_stays_a_plain_folder_under_data(name: str) -> None:
    try:
        check_new_set_name(name)
    except typer.Exit as stop:
        assert stop.exit_code == 2
        return
    assert SET_NAME.fullmatch(name) and name not in RESERVED_FOLDERS
    data = Path("/srv/data")
    assert (data / name).resolve().parent == data and name not in ("synthetic", "external")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    extents=st.tuples(*[st.floats(0.0, 2.0)] * 3),
    inward=st.booleans(),
    suffix=st.sampled_from([".obj", ".stl", ".ply"]),
)
def test_a_closed_mesh_loads_outward_and_in_size_or_is_refused(
    tmp_path_factory: pytest.TempPathFactory, extents: tuple, inward: bool, suffix: str
) -> None:
    box = trimesh.creation.box(extents)
    if inward:
        box.invert()
    path = tmp_path_factory.mktemp("m") / f"box{suffix}"
    box.export(path)
    try:
        mesh = load_user_mesh(path, require_watertight=True)
    except MeshError as err:
        assert str(path) in str(err)
        return
    assert mesh.volume > 0 and mesh.extents.max() <= 1.0
    assert np.allclose(np.sort(mesh.extents), np.sort(extents), atol=1e-6)


@FEW
@given(
    width=st.integers(16, 10**6),
    height=st.integers(16, 10**6),
    points=st.integers(128, 10**9),
    batch=st.integers(1, 10**7),
)
def test_a_size_is_accepted_only_where_the_configs_arithmetic_fits_the_memory(
    tmp_path_factory: pytest.TempPathFactory, width: int, height: int, points: int, batch: int
) -> None:
    """On a machine of 8 GiB: a view's float64 rays and depth (32 bytes a pixel) and a
    training step's points (4 bytes x (3 + 64 features) each, x batch) must fit, or the
    config is refused naming the keys; never a MemoryError later."""
    from unittest import mock

    import l2g.params as P

    path = tmp_path_factory.mktemp("p") / "overlay.yaml"
    budget = {"settings": {"batch12": {"batch_size": batch}, "large": {"points": points}}}
    sizes = {"render": {"width": width, "height": height}, "model": {"points": points},
             "train": {"batch_size": batch}, "budget": budget}  # fmt: skip
    path.write_text(yaml.safe_dump({**MINE, **sizes}))
    memory = 8 * 2**30
    fits = width * height * 32 <= memory and points * batch * 4 * 67 <= memory
    with mock.patch.object(P, "machine_memory", lambda: memory):
        try:
            cfg = load_config(ROOT / "params.yaml", path)
        except ConfigError as err:
            assert not fits and "needs at least" in str(err) and "8.0 GiB" in str(err), err
            return
    assert fits and cfg.render.width == width and cfg.model.points == points


PARTS = st.sampled_from(["data", "reports", "profiles", "smoke", "paper", "mine", ".", "..", "x"])


@FEW
@given(
    data=st.lists(PARTS, min_size=1, max_size=4).map("/".join),
    slash=st.sampled_from(["", "/", "//"]),
    dot=st.sampled_from(["", "./"]),
)
def test_a_profiles_data_folder_is_its_own_under_data_profiles_or_refused(
    tmp_path_factory: pytest.TempPathFactory, data: str, slash: str, dot: str
) -> None:
    """Whatever paths.data is spelled as (trailing slashes, ./, ..), an accepted profile's
    folder resolves strictly inside data/profiles/ and neither equals, holds nor sits inside
    another profile's; else the config is refused naming paths.data."""
    path = tmp_path_factory.mktemp("p") / "overlay.yaml"
    given_path = dot + data + slash
    path.write_text(yaml.safe_dump({**MINE, "paths": {**MINE["paths"], "data": given_path}}))
    try:
        cfg = load_config(ROOT / "params.yaml", path)
    except ConfigError as err:
        assert "paths.data" in str(err)
        return
    folder = (ROOT / cfg.paths.data).resolve()
    profiles = (ROOT / "data" / "profiles").resolve()
    assert folder.is_relative_to(profiles) and folder != profiles
    for other in ("smoke", "cpu-full", "paper", "released"):
        theirs = (ROOT / load_config(ROOT / "params.yaml", other).paths.data).resolve()
        assert folder != theirs and theirs not in folder.parents and folder not in theirs.parents
