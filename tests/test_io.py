"""Atomic writes: the user's umask decides an output's permissions, and a failed write
leaves the old file and no temporary file behind."""

from __future__ import annotations

import errno
import json
import os
import shutil
import stat
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from l2g.io import atomic_path, current_umask, write_bytes, write_json, write_npz, write_text
from l2g.tracking.recording import record_scalars
from l2g.training.checkpoints import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    load_checkpoint,
    save_checkpoint,
)


@pytest.fixture
def umask() -> Iterator[Callable[[int], None]]:
    """Set the process's umask for the test; the old one is restored after it."""
    old = os.umask(0o022)
    os.umask(old)
    yield os.umask
    os.umask(old)


def _checkpoint(path: Path) -> None:
    save_checkpoint(
        path,
        {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "model": "l2g", "step": 1},
    )


# every kind of output the stages write: reports and tables (text), metrics (JSON),
# predictions (.npz), checkpoints (torch), recordings (.rrd)
WRITERS: dict[str, Callable[[Path], object]] = {
    "tables.md": lambda p: write_text(p, "# Results\n"),
    "metrics.json": lambda p: write_json(p, {"sim_success": {"10": 0.5}}),
    "view_0.npz": lambda p: write_npz(p, scores=np.arange(3.0)),
    "checkpoint.pt": _checkpoint,
    "train.rrd": lambda p: record_scalars(p, [{"step": 0, "loss": 1.0}]),
}


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
@pytest.mark.parametrize("name", list(WRITERS))
def test_outputs_take_the_umask_permissions(tmp_path: Path, umask, name: str, mask, mode):
    umask(mask)
    path = tmp_path / "out" / name
    WRITERS[name](path)
    assert _mode(path) == mode, f"{name}: {oct(_mode(path))} under umask {oct(mask)}"
    assert os.listdir(path.parent) == [name]  # no temporary file left
    assert current_umask() == mask  # reading it left it as it was


def test_a_replaced_file_takes_the_umask_permissions(tmp_path: Path, umask):
    path = tmp_path / "metrics.json"
    umask(0o077)
    write_json(path, {"a": 1})
    umask(0o022)
    write_json(path, {"a": 2})
    assert _mode(path) == 0o644 and json.loads(path.read_text()) == {"a": 2}


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary_file(tmp_path: Path):
    path = tmp_path / "tables.md"
    write_text(path, "old\n")
    with pytest.raises(RuntimeError, match="disk full"):
        with atomic_path(path) as tmp:
            tmp.write_text("half of the new")
            raise RuntimeError("disk full")
    assert path.read_text() == "old\n"
    assert os.listdir(tmp_path) == ["tables.md"]


class _FailsMidway:
    """An object whose pickling fails inside torch.save, once it has opened the file."""

    def __reduce__(self):
        raise OSError("disk full")


def test_a_failed_checkpoint_keeps_the_old_checkpoint(tmp_path: Path):
    path = tmp_path / "checkpoint.pt"
    _checkpoint(path)
    payload = {"format": CHECKPOINT_FORMAT, "weights": torch.zeros(1000), "x": _FailsMidway()}
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, payload)
    assert load_checkpoint(path)["step"] == 1
    assert os.listdir(tmp_path) == ["checkpoint.pt"]


def test_a_full_disk_is_an_error_naming_the_output(tmp_path: Path, monkeypatch):
    path = tmp_path / "views" / "obj.npz"
    write_npz(path, a=np.zeros(3))

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(np.lib.format, "write_array", full)
    with pytest.raises(OSError) as caught:
        write_npz(path, a=np.ones(3))
    assert caught.value.errno == errno.ENOSPC and caught.value.filename == str(path)
    assert np.load(path)["a"].tolist() == [0.0, 0.0, 0.0]  # the old file, whole
    assert os.listdir(path.parent) == ["obj.npz"]


def test_torch_on_a_full_disk_is_an_error_naming_the_file(tmp_path: Path, monkeypatch):
    path = tmp_path / "encoded.pt"  # the per-view cache: torch.save writes the file itself
    write_bytes(path, b"old")

    def failing_save(*args, **kwargs):
        raise RuntimeError("basic_ios::clear: iostream error")  # what torch's writer says

    monkeypatch.setattr(torch, "save", failing_save)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: shutil._ntuple_diskusage(10**9, 10**9, 0))
    with pytest.raises(OSError) as caught:
        with atomic_path(path) as tmp:
            torch.save({"x": 1}, tmp)
    assert caught.value.errno == errno.ENOSPC and caught.value.filename == str(path)
    assert path.read_bytes() == b"old" and os.listdir(tmp_path) == ["encoded.pt"]


def test_checkpoints_and_npz_files_are_the_same_bytes_when_written_again(tmp_path: Path):
    torch.manual_seed(0)
    payload = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "model": "l2g",
               "step": 3, "state_dict": torch.nn.Linear(3, 4).state_dict()}  # fmt: skip
    save_checkpoint(tmp_path / "a" / "checkpoint.pt", payload)
    save_checkpoint(tmp_path / "b" / "checkpoint.pt", payload)
    arrays = {"points": np.random.default_rng(0).random((50, 3)), "hash": np.array("k")}
    write_npz(tmp_path / "a" / "v.npz", **arrays)
    time.sleep(2.1)  # a zip stamps members to 2 s: numpy's own writer differs by now
    write_npz(tmp_path / "b" / "v.npz", **arrays)
    for name in ("checkpoint.pt", "v.npz"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    loaded = np.load(tmp_path / "b" / "v.npz")
    assert np.array_equal(loaded["points"], arrays["points"]) and str(loaded["hash"]) == "k"


def _repository(tmp_path: Path) -> Path:
    repo = tmp_path / "repo"
    (repo / "data").mkdir(parents=True)
    (repo / "reports").mkdir()
    (repo / "dvc.yaml").write_text("stages: {}\n")
    return repo


@pytest.mark.parametrize("folder", ["data/synthetic", "data/profiles/mine", "reports/figures"])
def test_a_write_through_a_link_out_of_data_or_reports_is_refused(tmp_path: Path, folder: str):
    """A set folder, a profile's data folder or a reports folder that is a link elsewhere:
    the write is refused naming the target, and nothing is made or written where it led."""
    from l2g.paths import OutsideError

    repo, elsewhere = _repository(tmp_path), tmp_path / "elsewhere"
    elsewhere.mkdir()
    (repo / folder).parent.mkdir(parents=True, exist_ok=True)
    (repo / folder).symlink_to(elsewhere)
    for write in (lambda p: write_text(p, "x"), lambda p: write_npz(p, a=np.zeros(2)),
                  lambda p: save_checkpoint(p, {"step": 1})):  # fmt: skip
        target = repo / folder / "views" / "obj.npz"
        with pytest.raises(OutsideError, match=r"outside .*views/obj.npz") as caught:
            write(target)
        assert caught.value.filename == str(target)  # the CLI prints it as one line
    assert os.listdir(elsewhere) == []  # not even the views/ folder


def test_data_itself_may_be_a_link_and_a_last_name_link_is_replaced(tmp_path: Path):
    """data/ on another disk is fine (what is below it resolves inside it); a link as the
    file's own name is replaced by the new file, and the file it pointed to is untouched."""
    repo, disk = tmp_path / "repo", tmp_path / "disk"
    (repo / "reports").mkdir(parents=True)
    (repo / ".git").mkdir()
    disk.mkdir()
    (repo / "data").symlink_to(disk)
    write_json(repo / "data" / "synthetic" / "manifest.json", {"objects": []})
    assert json.loads((disk / "synthetic" / "manifest.json").read_text()) == {"objects": []}
    secret = tmp_path / "secret.txt"
    secret.write_text("keep")
    (repo / "reports" / "tables.md").symlink_to(secret)
    write_text(repo / "reports" / "tables.md", "# Results\n")
    assert secret.read_text() == "keep" and not (repo / "reports" / "tables.md").is_symlink()
    outside = tmp_path / "mine" / "out.json"  # not under a repository's data/ or reports/
    write_json(outside, {"a": 1})
    assert json.loads(outside.read_text()) == {"a": 1}


def test_a_sets_file_is_read_only_from_inside_its_folder(tmp_path: Path):
    from l2g.paths import OutsideError, resolve_inside

    folder = tmp_path / "released" / "set"
    (folder / "meshes").mkdir(parents=True)
    (folder / "meshes" / "a.obj").write_text("v 0 0 0\n")
    (folder / "meshes" / "b.obj").symlink_to("/etc/passwd")
    assert resolve_inside(folder, "meshes/a.obj") == (folder / "meshes" / "a.obj").resolve()
    for name in ("meshes/b.obj", "../../../../etc/passwd.obj", "/etc/passwd"):
        with pytest.raises(OutsideError, match="outside"):
            resolve_inside(folder, name)
