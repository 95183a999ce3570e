"""`l2g-exp repro`: the whole pipeline on a profile.

The default profile is `dvc repro`: its outputs are data/ and reports/, the results on main.
Every other profile writes folders of its own (its `paths`: data/profiles/<name>,
reports/profiles/<name>) and runs as a DVC experiment, `dvc exp run -S <its keys>`, so that
`dvc exp show` lists it beside the default. DVC writes an experiment's params and lock into
the workspace's params.yaml and dvc.lock; here they are kept with the profile's results
(reports/profiles/<name>/params.yaml, dvc.lock) and the workspace's own are put back, so a
profile run leaves the default's files as they were (`git status` shows only the profile's
folder). The kept lock is the next run's starting point: finished stages are not run again.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import yaml

from l2g.config import Config, ConfigError
from l2g.io import write_bytes
from l2g.params import load_config, read_profile
from l2g.tracking.tracker import local_store, tracking_uri

DEFAULT = "default"


def profile_overrides(params: Path, profile: str) -> list[str]:
    """The profile's keys as `dvc exp run -S` overrides ("train.steps=4000", lists and
    strings as JSON), after checking that params.yaml with the profile is a valid config."""
    load_config(params, profile)
    overlay = read_profile(params, profile)
    base = yaml.safe_load(Path(params).read_text()) or {}

    def flat(data: dict, under: dict, prefix: str = "") -> list[str]:
        out = []
        for key, value in data.items():
            if isinstance(value, dict) and under.get(key):
                out += flat(value, under[key], f"{prefix}{key}.")
            elif isinstance(value, dict):  # names params.yaml's empty mapping lacks: add them
                out.append(f"++{prefix}{key}={hydra_value(value)}")
            else:
                out.append(f"{prefix}{key}={json.dumps(value, separators=(',', ':'))}")
        return out

    return flat(overlay, base)


def hydra_value(value: object) -> str:
    """A value in the override grammar of `dvc exp run -S` (Hydra's): mappings with bare
    keys, strings quoted, the rest as JSON."""
    if isinstance(value, dict):
        return "{" + ",".join(f"{k}:{hydra_value(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ",".join(hydra_value(v) for v in value) + "]"
    return json.dumps(value)


def repro_command(params: Path, profile: str) -> list[str]:
    """`dvc repro` for the default profile; `dvc exp run -S ...` with another's keys."""
    folder = Path(params).resolve().parent
    check_released(load_config(params, None if profile == DEFAULT else profile), folder, profile)
    if profile == DEFAULT:
        if Path(params).name != "params.yaml" or not (folder / "dvc.yaml").is_file():
            raise ConfigError(
                f"{params}: `dvc repro` reads the params.yaml beside dvc.yaml, so --params "
                "must be a project's params.yaml; to run other settings, pass them as a "
                "profile (--profile FILE, a YAML of overrides: a DVC experiment)"
            )
        return ["dvc", "repro"]
    return [
        "dvc",
        "exp",
        "run",
        *(a for o in profile_overrides(params, profile) for a in ("-S", o)),
    ]


def check_released(config: Config, root: Path, profile: str) -> None:
    """Every folder the import stage is to read exists, before DVC starts (its own error
    would name the stage, not the key to set)."""
    for role, cfg in config.data.released.items():
        path = Path(cfg.path) if Path(cfg.path).is_absolute() else root / cfg.path
        if not path.is_dir():
            raise ConfigError(
                f"{path}: no folder there for data.released.{role}.path of profile {profile} "
                "(put the released set there, or link it, or set the key in the profile)"
            )


def results_folder(params: Path, profile: str) -> Path:
    """Where the profile's tables, figures and recordings are (its paths.reports)."""
    config = load_config(params, None if profile == DEFAULT else profile)
    return Path(params).resolve().parent / config.paths.reports


def where_results_are(root: Path, reports: Path | None = None) -> list[str]:
    """Lines saying where a finished run's tables, figures, recordings and dashboard are."""
    reports = Path(reports) if reports is not None else root / "reports"
    lines = [f"tables:     {reports / 'tables.md'} (the same numbers: tables.csv)"]
    figures = sorted((reports / "figures").glob("*.png"))
    if figures:
        lines.append(f"figures:    {reports / 'figures'}/ ({len(figures)} PNG)")
    if (reports / "claims.md").is_file():
        lines.append(f"claims:     {reports / 'claims.md'}")
    recordings = sorted((reports / "recordings").glob("*.rrd"))
    lines.append(
        f"recordings: {reports / 'recordings'}/ ({len(recordings)} .rrd; l2g-exp view FILE)"
    )
    store = tracking_uri(root)
    if local_store(store) is None:
        lines.append(f"dashboard:  {store} (MLFLOW_TRACKING_URI)")
    else:
        lines.append(f"dashboard:  l2g-exp ui, then http://127.0.0.1:5000 (store {store})")
    return lines


@contextlib.contextmanager
def _one_at_a_time(root: Path) -> Iterator[None]:
    """Refuse a second profile run in the same repository while one is going: both would
    swap the same dvc.lock."""
    folder = root / ".dvc" / "tmp"
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "l2g-repro.lock", "w") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(
                f"{root}: another `l2g-exp repro --profile` is running in this repository"
            ) from None
        yield


@contextlib.contextmanager
def profile_workspace(params: Path, profile: str) -> Iterator[Path]:
    """The workspace set up for a profile's experiment and put back afterwards, whatever
    happens in between (an error, Ctrl-C): the profile's own kept dvc.lock in place (none on
    its first run), then its params.yaml and dvc.lock kept in its results folder and the
    workspace's restored byte for byte. Yields the results folder."""
    params = Path(params).resolve()
    root = params.parent
    results = results_folder(params, profile)
    lock = root / "dvc.lock"
    with _one_at_a_time(root):
        saved = {path: path.read_bytes() if path.is_file() else None for path in (lock, params)}
        kept = results / "dvc.lock"
        if kept.is_file():
            write_bytes(lock, kept.read_bytes())
        elif lock.exists():
            lock.unlink()
        try:
            yield results
        finally:
            if lock.is_file():  # DVC ran stages: keep what it made them with
                write_bytes(kept, lock.read_bytes())
                if params.is_file():
                    write_bytes(results / "params.yaml", params.read_bytes())
            for path, data in saved.items():
                if data is None:
                    path.unlink(missing_ok=True)
                else:
                    write_bytes(path, data)


def dvc_executable() -> str:
    """The dvc of this environment (beside the running Python, so `.venv/bin/l2g-exp repro`
    works without the venv on PATH), else the one on PATH."""
    beside = Path(sys.executable).parent / "dvc"
    found = str(beside) if beside.is_file() else shutil.which("dvc")
    if found is None:
        raise ConfigError("dvc: not found beside this Python or on PATH; install the project")
    return found


def run_profile(params: Path, profile: str) -> tuple[int, Path]:
    """Run the pipeline on a profile (the command of `repro_command`); returns DVC's exit
    code and the profile's results folder."""
    params = Path(params).resolve()
    env = dict(os.environ, DVC_NO_ANALYTICS=os.environ.get("DVC_NO_ANALYTICS", "1"))
    # the stages' `python` must be this environment's, as `dvc` is, venv on PATH or not
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    cmd = [dvc_executable(), *repro_command(params, profile)[1:]]
    if profile == DEFAULT:
        return subprocess.call(cmd, env=env, cwd=params.parent), results_folder(params, profile)
    with profile_workspace(params, profile) as results:
        code = subprocess.call(cmd, env=env, cwd=params.parent)
    return code, results
