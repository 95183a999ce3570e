"""Where a checkout's things live: the repository root (the MLflow store and git live there),
the root a profile's reports folder belongs to, and two fixed places under a profile's data
folder (DeCo's pretrained weights, the training runs' per-view cache). Plain path arithmetic,
no I/O beyond looking for dvc.yaml or .git: every layer may import it."""

from __future__ import annotations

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
