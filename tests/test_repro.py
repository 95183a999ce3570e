"""`l2g-exp repro --profile`: a profile's experiment swaps in its own dvc.lock and puts the
workspace's params.yaml and dvc.lock back, whatever happens; profiles have folders of
their own."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from l2g.config import ConfigError
from l2g.params import load_config
from l2g.repro import profile_workspace, results_folder

ROOT = Path(__file__).resolve().parents[1]


def workspace(tmp_path: Path) -> Path:
    shutil.copy(ROOT / "params.yaml", tmp_path / "params.yaml")
    shutil.copytree(ROOT / "profiles", tmp_path / "profiles")
    (tmp_path / "dvc.lock").write_text("schema: '2.0'\nstages: {default: {}}\n")
    return tmp_path / "params.yaml"


def test_every_profile_has_folders_of_its_own() -> None:
    default = load_config(ROOT / "params.yaml").paths
    assert (default.data, default.reports) == ("data", "reports")
    for name in ("smoke", "cpu-full", "paper"):
        paths = load_config(ROOT / "params.yaml", name).paths
        assert paths.data == f"data/profiles/{name}" and paths.reports == f"reports/profiles/{name}"


def test_a_profile_sharing_the_defaults_folders_is_refused(tmp_path: Path) -> None:
    mine = tmp_path / "mine.yaml"
    mine.write_text("profile: mine\ntrain:\n  steps: 400\n")
    with pytest.raises(ConfigError, match="paths.data: data/profiles/mine"):
        load_config(ROOT / "params.yaml", mine)
    mine.write_text("profile: mine\npaths:\n  data: ../elsewhere\n  reports: reports/mine\n")
    with pytest.raises(ConfigError, match="inside the repository"):
        load_config(ROOT / "params.yaml", mine)


def test_the_workspace_is_put_back_and_the_profiles_lock_kept(tmp_path: Path) -> None:
    params = workspace(tmp_path)
    original = {p: p.read_bytes() for p in (params, tmp_path / "dvc.lock")}
    with profile_workspace(params, "smoke") as results:
        assert results == tmp_path / "reports" / "profiles" / "smoke"
        assert not (tmp_path / "dvc.lock").exists()  # the first run starts without a lock
        params.write_text(params.read_text() + "# the experiment's params\n")
        (tmp_path / "dvc.lock").write_text("schema: '2.0'\nstages: {smoke: {}}\n")
    assert {p: p.read_bytes() for p in original} == original
    assert "smoke: {}" in (results / "dvc.lock").read_text()
    assert (results / "params.yaml").read_text().endswith("# the experiment's params\n")
    with profile_workspace(params, "smoke"):  # the next run starts from the kept lock
        assert "smoke: {}" in (tmp_path / "dvc.lock").read_text()
    assert {p: p.read_bytes() for p in original} == original


def test_the_workspace_is_put_back_after_an_error(tmp_path: Path) -> None:
    params = workspace(tmp_path)
    original = {p: p.read_bytes() for p in (params, tmp_path / "dvc.lock")}
    with pytest.raises(KeyboardInterrupt), profile_workspace(params, "smoke"):
        (tmp_path / "dvc.lock").write_text("half-written")
        raise KeyboardInterrupt
    assert {p: p.read_bytes() for p in original} == original
    assert (results_folder(params, "smoke") / "dvc.lock").read_text() == "half-written"


def test_one_profile_run_at_a_time(tmp_path: Path) -> None:
    params = workspace(tmp_path)
    with profile_workspace(params, "smoke"):
        with pytest.raises(ConfigError, match="another"), profile_workspace(params, "cpu-full"):
            pass
