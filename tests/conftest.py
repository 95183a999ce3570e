"""Shared fixtures. The smoke profile's pipeline runs once per test session through the
real `l2g-exp repro --profile smoke` in a user's clone of the repository (committed
reports/ included); later tests read what it wrote under its own folders."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("DVC_NO_ANALYTICS", "1")
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
os.environ.setdefault("DO_NOT_TRACK", "true")


def tool_env() -> dict[str, str]:
    """The environment for subprocesses: this interpreter's bin first on PATH."""
    env = dict(os.environ, DVC_NO_ANALYTICS="1", MLFLOW_DISABLE_TELEMETRY="true")
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    return env


def run(
    cmd: list[str], cwd: Path, timeout: float = 600, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess:
    """Run a command with tool_env() (and `env` on top of it); fail with its output."""
    proc = subprocess.run(
        cmd, cwd=cwd, env={**tool_env(), **(env or {})}, capture_output=True, text=True,
        timeout=timeout,
    )  # fmt: skip
    if proc.returncode != 0:
        raise AssertionError(
            f"{' '.join(cmd)} failed ({proc.returncode}):\n"
            f"{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
        )
    return proc


SMOKE_DATA = Path("data/profiles/smoke")  # the smoke profile's own folders (its paths)
SMOKE_REPORTS = Path("reports/profiles/smoke")
SMOKE_PARAMS = SMOKE_REPORTS / "params.yaml"  # the experiment's params, kept with its results


def user_clone(dest: Path) -> Path:
    """The working tree as a user's clone of it holds it: every tracked file and every
    untracked one git does not ignore (reports/, dvc.lock and README included), committed
    in a new git repository."""
    listed = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard", "-z"],
        cwd=ROOT, capture_output=True, check=True,
    ).stdout.decode().split("\0")  # fmt: skip
    for name in filter(None, listed):
        src = ROOT / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    run(["git", "init", "-q"], dest)
    run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "add", "-A"], dest)
    run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "clone"], dest)
    return dest


@dataclasses.dataclass(frozen=True)
class SmokeRun:
    repo: Path
    status: str  # `git status --porcelain` right after the run
    seconds: float
    output: str
    stage_modules: Path  # what each stage process imported (tests/test_stage_deps.py)
    reused: bool  # L2G_SMOKE_REPO: an earlier clone, whose finished stages did not run again


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory: pytest.TempPathFactory) -> SmokeRun:
    """`l2g-exp repro --profile smoke` in a user's clone of the repository, once (with
    L2G_SMOKE_REPO=<a clone of an earlier session>, in that clone: the run finds every stage
    done, for iterating on the tests that read it)."""
    reuse = os.environ.get("L2G_SMOKE_REPO")
    repo = Path(reuse) if reuse else user_clone(tmp_path_factory.mktemp("smoke") / "repo")
    modules = repo.parent / "stage-modules"
    start = time.perf_counter()
    proc = run(
        ["l2g-exp", "repro", "--profile", "smoke"], repo, timeout=1200,
        env={"L2G_STAGE_MODULES": str(modules)},
    )  # fmt: skip
    seconds = time.perf_counter() - start
    status = run(["git", "status", "--porcelain", "--untracked-files=normal"], repo).stdout
    return SmokeRun(repo, status, seconds, proc.stdout, modules, bool(reuse))


@pytest.fixture(scope="session")
def smoke_repo(smoke_run: SmokeRun) -> Path:
    """The clone the smoke profile ran in; its outputs are under SMOKE_DATA, SMOKE_REPORTS."""
    return smoke_run.repo
