"""Where a checkout's things live: the repository root (the MLflow store and git live there),
the root a profile's reports folder belongs to, and two fixed places under a profile's data
folder (DeCo's pretrained weights, the training runs' per-view cache), and the check that a
write under data/ or reports/ stays inside it (`check_inside`). Path arithmetic, no I/O beyond
looking for dvc.yaml or .git and following links: every layer may import it."""

from __future__ import annotations

import errno
import os
from pathlib import Path

_EXPS_MARKER = os.sep + os.path.join(".dvc", "tmp", "exps") + os.sep


def repo_root(start: str | Path | None = None) -> Path:
    """The repository root: the nearest folder above `start` (default: the cwd) holding
    dvc.yaml or .git; inside a DVC temporary experiment copy, the repository it was copied
    from."""
    here = Path(start or Path.cwd()).resolve()
    text = str(here)
    if _EXPS_MARKER in text + os.sep:
        return Path((text + os.sep).split(_EXPS_MARKER)[0])
    for folder in (here, *here.parents):
        if (folder / "dvc.yaml").exists() or (folder / ".git").exists():
            return folder
    return here


def in_experiment_copy(start: str | Path | None = None) -> bool:
    """Whether `start` (default: the cwd) lies in one of DVC's temporary experiment copies
    (.dvc/tmp/exps/...), where a run leaves the workspace's own files alone."""
    return _EXPS_MARKER in str(Path(start or Path.cwd()).resolve()) + os.sep


def project_root(reports_root: Path) -> Path:
    """The repository a reports folder belongs to (the MLflow store and git live there): the
    nearest folder above it with dvc.yaml or .git (a profile's reports/profiles/<name> too),
    else the folder above it."""
    start = Path(reports_root).resolve()
    for folder in (start, *start.parents):
        if (folder / "dvc.yaml").exists() or (folder / ".git").exists():
            return repo_root(folder)
    return start.parent


def pretrained_path(data_root: Path = Path("data")) -> Path:
    """Where the pretrain_deco stage writes DeCo's weights."""
    return Path(data_root) / "pretrain" / "deco.pt"


def cache_folder(data_root: Path = Path("data")) -> Path:
    """The per-view precomputation cache of the training runs (`l2g.training.train.cached`)."""
    return Path(data_root) / "cache"


# ------------------------------------------------------------ writes stay in their folder
# The folders of a repository its stages write: data/ and reports/ (a profile's are inside
# them, l2g.params.check_paths). Either may itself be a link (data/ on a bigger disk), but
# nothing below them may lead outside: a set folder, a run folder or a profile's folder that
# is a link elsewhere would have the stages write there.
OUTPUT_FOLDERS = ("data", "reports")


class OutsideError(OSError):
    """A target under a repository's data/ or reports/ whose real path (links followed)
    leaves that folder: refused before anything is made or written."""


def _is_repository(folder: Path) -> bool:
    return (folder / "dvc.yaml").exists() or (folder / ".git").exists()


def output_folder(path: str | Path) -> Path | None:
    """The repository's data/ or reports/ that `path` lies under as written (no link
    followed; relative to the cwd): the nearest ancestor of that name whose parent holds
    dvc.yaml or .git; None for a path under neither (a user's --out, a folder elsewhere)."""
    lexical = Path(os.path.abspath(path))
    for folder in lexical.parents:
        if folder.name in OUTPUT_FOLDERS and _is_repository(folder.parent):
            return folder
    return None


def check_inside(path: str | Path) -> None:
    """Refuse (OutsideError, naming `path`) a path under a repository's data/ or reports/
    whose folder resolves outside it: a link below data/ or reports/ that leads elsewhere.
    The last name itself may be a link: a write renames a new file onto it, replacing the
    link, and never writes where it pointed."""
    folder = output_folder(path)
    if folder is None:
        return
    lexical = Path(os.path.abspath(path))
    real = lexical.parent.resolve() / lexical.name
    if not real.is_relative_to(folder.resolve()):
        raise OutsideError(
            errno.EXDEV,
            f"refused: its folder leads to {real.parent}, outside {folder} (a link below "
            f"{folder.name}/); remove the link or write elsewhere",
            str(path),
        )


def resolve_inside(folder: str | Path, name: str | Path) -> Path:
    """`name` (relative, as a file of a set lists it) under `folder`, links followed, refused
    (OutsideError) where it is absolute, climbs out with '..' or resolves outside `folder`
    (a link to /etc/passwd): how a set's files are read only from inside its folder."""
    base = Path(folder).resolve()
    target = (base / name).resolve()
    if Path(name).is_absolute() or not target.is_relative_to(base):
        raise OutsideError(
            errno.EXDEV, f"refused: {name} leads outside {folder} (to {target})", str(name)
        )
    return target
