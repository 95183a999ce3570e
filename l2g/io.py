"""Atomic file writing: every output is written to a temporary file and renamed, so an
interrupted stage never leaves a half-written file behind. Outputs get the permissions of
any file the user creates (0o666 less the umask: 0644 under umask 022), not the 0600 of a
temporary file. A target under a repository's data/ or reports/ whose folder is a link
leading outside it is refused before anything is made (`l2g.paths.check_inside`)."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import pickle
import shutil
import tempfile
import threading
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from l2g.paths import check_inside

_UMASK_LOCK = threading.Lock()
ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)  # the earliest time a zip member can carry
LOW_DISK = 16 * 2**20  # bytes free below which a failed write is a full disk


def current_umask() -> int:
    """The process's umask, read per call (a caller may change it between writes).

    os.umask reads it only by setting it, so it is set to 0o077 and back at once. The lock
    keeps two threads here from interleaving (one would take the other's 0o077 for the
    umask and restore that); a file another thread creates in that instant is private
    rather than world-writable."""
    with _UMASK_LOCK:
        mask = os.umask(0o077)
        os.umask(mask)
    return mask


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it onto `path` if the block succeeds.

    The temporary name keeps the final suffix (or `suffix`) so that libraries which choose
    a format by extension (trimesh, numpy) write the right one. The file is given the
    umask's permissions (mkstemp makes it 0600) just before the rename; if the block
    raises, the temporary file is removed and `path` is left as it was. A write that fails
    (a full disk, a read-only folder) is an OSError naming `path`, not the temporary file,
    also when torch's writer reports a full disk as a RuntimeError. A target under data/ or
    reports/ that resolves outside it (a link) is an `l2g.paths.OutsideError` naming `path`,
    before any folder is made.
    """
    path = Path(path)
    check_inside(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        dir=path.parent, prefix=f".{path.name}.", suffix=suffix or "".join(path.suffixes)
    )
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o666 & ~current_umask())
        os.replace(tmp_path, path)
    except OSError as err:
        if err.filename not in (None, str(tmp_path), tmp_path):
            raise  # another file's error: it names that file
        raise OSError(err.errno, f"could not write it: {err.strerror or err}", str(path)) from err
    except (
        RuntimeError
    ) as err:  # torch.save on a full disk: "basic_ios::clear", "...failed writing"
        if shutil.disk_usage(path.parent).free >= LOW_DISK:
            raise
        raise OSError(errno.ENOSPC, f"could not write it: no space left on device ({err})",
                      str(path)) from err  # fmt: skip
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json(path: str | os.PathLike, obj: Any) -> None:
    write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


def write_npz(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    """np.savez_compressed's format through a temporary file, the same bytes for the same
    arrays: numpy stamps each member with the time of writing, here every member carries
    ZIP_EPOCH, so a rerun that changes nothing changes no file (DVC sees no change)."""
    with atomic_path(path, suffix=".npz") as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            for name, value in arrays.items():
                info = zipfile.ZipInfo(f"{name}.npy", date_time=ZIP_EPOCH)
                info.compress_type = zipfile.ZIP_DEFLATED
                with archive.open(info, "w", force_zip64=True) as member:
                    np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


class _ValuePickler(pickle.Pickler):
    """A pickler without a memo (pickle's fast mode): each object is written by its value,
    never as a reference to an equal one written before, so the bytes do not depend on which
    objects happen to be shared. A run resumed from a checkpoint holds the history it loaded
    (its keys and numbers unpickled objects) beside rows it makes itself (the keys the code's
    own strings): with a memo the two pickled differently. Needs no reference cycles."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.fast = True


class _ByValue:
    """The pickle module torch.save is given: pickle, with _ValuePickler."""

    Pickler = _ValuePickler
    Unpickler = pickle.Unpickler


def save_torch(path: str | os.PathLike, obj: Any) -> None:
    """torch.save through memory, then atomically to `path`: the same bytes for the same
    values (torch names the archive inside a file after the file, and the temporary file's
    name is random; the pickle has no memo, _ValuePickler, so a resumed run's checkpoint is
    the uninterrupted run's bytes). torch is imported here only: the module stays light."""
    import io

    import torch

    buffer = io.BytesIO()
    torch.save(obj, buffer, pickle_module=_ByValue)
    write_bytes(path, buffer.getvalue())


PACKAGE = Path(__file__).resolve().parent


def source_hash(*names: str) -> str:
    """A short hash of the package's source files `names` (files or folders, relative to
    l2g/), to tag outputs with the code that made them."""
    digest = hashlib.sha256()
    for name in names:
        path = PACKAGE / name
        for file in sorted(path.rglob("*.py")) if path.is_dir() else [path]:
            digest.update(file.relative_to(PACKAGE).as_posix().encode())
            digest.update(file.read_bytes())
    return digest.hexdigest()[:12]
