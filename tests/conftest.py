"""Shared fixtures. The smoke profile's pipeline runs once per test session through the
real `dvc repro` in a temporary git repository; later tests read what it wrote."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from l2g.config import load_params

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("DVC_NO_ANALYTICS", "1")
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
os.environ.setdefault("DO_NOT_TRACK", "true")


def tool_env() -> dict[str, str]:
    """The environment for subprocesses: this interpreter's bin first on PATH."""
    env = dict(os.environ, DVC_NO_ANALYTICS="1", MLFLOW_DISABLE_TELEMETRY="true")
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    return env


def run(cmd: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        cmd, cwd=cwd, env=tool_env(), capture_output=True, text=True, timeout=timeout
    )
    if proc.returncode != 0:
        raise AssertionError(
            f"{' '.join(cmd)} failed ({proc.returncode}):\n"
            f"{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
        )
    return proc


def make_repo(dest: Path, profile: str) -> Path:
    """A git repository with the project's pipeline and params.yaml = default + profile."""
    dest.mkdir(parents=True)
    for name in ("l2g", "stages", "profiles", ".dvc"):
        shutil.copytree(
            ROOT / name, dest / name, ignore=shutil.ignore_patterns("__pycache__", "tmp", "cache")
        )
    for name in ("dvc.yaml", ".gitignore", "pyproject.toml"):
        shutil.copy2(ROOT / name, dest / name)
    params = load_params(ROOT / "params.yaml", profile)
    (dest / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    run(["git", "init", "-q"], dest)
    run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "add", "-A"], dest)
    run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "smoke"], dest)
    return dest


@pytest.fixture(scope="session")
def smoke_repo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The smoke profile's pipeline, run once through `dvc repro`."""
    repo = make_repo(tmp_path_factory.mktemp("smoke") / "repo", "smoke")
    run(["dvc", "repro"], repo)
    return repo
