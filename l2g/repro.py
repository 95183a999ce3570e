"""`l2g-exp repro`: the whole pipeline on a profile.

The default profile is `dvc repro`: its outputs are data/ and reports/, the results on main.
Every other profile writes folders of its own (its `paths`: data/profiles/<name>,
reports/profiles/<name>) and runs as a DVC experiment, `dvc exp run -S <its keys>`, so that
`dvc exp show` lists it beside the default. DVC writes an experiment's params and lock into
the workspace's params.yaml and dvc.lock; here they are kept with the profile's results
(reports/profiles/<name>/params.yaml, dvc.lock) and the workspace's own are put back, so a
profile run leaves the default's files as they were (`git status` shows only the profile's
folder). The kept lock is the next run's starting point: finished stages are not run again.
DVC's metrics file has one path for every profile (reports/headline.json, so that `dvc exp
show` lines the experiments up); it is swapped the same way, the profile's own copy being
reports/profiles/<name>/headline.json.

On a profile's first run DVC's checkout warns once per cached output that its lock has no
entry for ("No file hash info found for ... It won't be created."): the stages make them.
Those lines are replaced by one that says so (`DvcWarnings`); every other line of DVC's and
the stages' output passes as it is.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import yaml

from l2g.config import Config, ConfigError
from l2g.io import write_bytes
from l2g.params import load_config, read_profile
from l2g.pipeline.main import DVC_METRICS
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
        lines.append(f"dashboard:  l2g-exp ui (prints the address of the runs; store {store})")
    lines.append(
        "DVC:        dvc exp show --drop '.*[./]' (success@10 per model, each experiment a row)"
    )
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


def _git(root: Path, *args: str) -> str | None:
    """A git command's output in `root`; None outside git or when it fails."""
    try:
        done = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    return done.stdout.strip()


@contextlib.contextmanager
def _git_state_kept(root: Path) -> Iterator[None]:
    """git's index and HEAD as they were before the block, whatever ends it: DVC stages the
    experiment's files and detaches HEAD while it runs, and an experiment stopped before
    DVC's own clean-up leaves both so (46 files staged after a Ctrl-C). The index file is put
    back byte for byte (a stale index.lock of the stopped run removed), a detached HEAD on
    the same commit re-attached to its branch. Outside git: nothing to keep."""
    path = _git(root, "rev-parse", "--git-path", "index")
    if path is None:
        yield
        return
    index = root / path
    lock = index.with_name(index.name + ".lock")
    saved, locked = (index.read_bytes() if index.is_file() else None), lock.exists()
    branch, head = _git(root, "symbolic-ref", "-q", "HEAD"), _git(root, "rev-parse", "HEAD")
    try:
        yield
    finally:
        if branch and _git(root, "symbolic-ref", "-q", "HEAD") != branch:
            if _git(root, "rev-parse", "HEAD") == head:
                _git(root, "symbolic-ref", "HEAD", branch)
        if lock.exists() and not locked:
            lock.unlink(missing_ok=True)
        if saved is not None and (not index.is_file() or index.read_bytes() != saved):
            write_bytes(index, saved)


@contextlib.contextmanager
def profile_workspace(params: Path, profile: str) -> Iterator[Path]:
    """The workspace set up for a profile's experiment and put back afterwards, whatever
    happens in between (an error, Ctrl-C, SIGTERM: `run_profile`): the profile's own kept
    dvc.lock and metrics file in place (none on its first run), then its params.yaml and
    dvc.lock kept in its results folder and the workspace's params.yaml, dvc.lock and metrics
    file restored byte for byte, and git's index and HEAD as they were. Yields the results
    folder."""
    params = Path(params).resolve()
    root = params.parent
    results = results_folder(params, profile)
    lock, metrics = root / "dvc.lock", root / DVC_METRICS
    with _one_at_a_time(root), _git_state_kept(root):
        shared = (lock, params, metrics)
        saved = {path: path.read_bytes() if path.is_file() else None for path in shared}
        kept, own = results / "dvc.lock", results / "headline.json"
        if kept.is_file():
            write_bytes(lock, kept.read_bytes())
            if own.is_file():  # the metrics file as the kept lock recorded it
                write_bytes(metrics, own.read_bytes())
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


STOP_GRACE = 60.0  # s: how long DVC and its stage get to end after a signal, before SIGKILL


def run_stoppable(
    cmd: list[str], env: dict[str, str], cwd: Path, stderr: Callable[[Any], None] | None = None
) -> tuple[int, int | None]:
    """Run `cmd` (DVC) in a process group of its own until it ends; SIGTERM or SIGINT to this
    process is passed on to that whole group as SIGINT (what Ctrl-C in a terminal sends: DVC
    and its stage end through their own clean-up, the stage's MLflow run KILLED), and after
    STOP_GRACE seconds the group is killed. `stderr`, where given, reads the command's stderr
    pipe in a thread (DvcWarnings.pump). Returns (exit code, the signal that stopped it or
    None)."""
    pipe = subprocess.PIPE if stderr else None
    proc = subprocess.Popen(cmd, env=env, cwd=cwd, start_new_session=True, stderr=pipe)
    reader = threading.Thread(target=stderr, args=(proc.stderr,), daemon=True) if stderr else None
    if reader:
        reader.start()
    try:
        return _wait_stoppable(proc)
    finally:
        if reader:
            reader.join(timeout=10)


def _wait_stoppable(proc: subprocess.Popen) -> tuple[int, int | None]:
    stopped: list[int] = []
    if threading.current_thread() is not threading.main_thread():  # no signals there
        return proc.wait(), None

    def forward(signum: int, frame: object) -> None:
        stopped.append(signum)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGINT)

    previous = {sig: signal.signal(sig, forward) for sig in (signal.SIGINT, signal.SIGTERM)}
    deadline = None
    try:
        while True:
            try:
                code = proc.wait(timeout=0.5)  # a wait the signal handler cannot cut short
                break
            except subprocess.TimeoutExpired:
                if stopped and deadline is None:
                    deadline = time.monotonic() + STOP_GRACE
                if deadline is not None and time.monotonic() > deadline:
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    with contextlib.suppress(ProcessLookupError):  # a stage DVC left behind
        os.killpg(proc.pid, signal.SIGKILL)
    return code, (stopped[0] if stopped else None)


def run_profile(params: Path, profile: str) -> tuple[int, Path]:
    """Run the pipeline on a profile (the command of `repro_command`); returns DVC's exit
    code and the profile's results folder. A profile's run stopped by SIGTERM or SIGINT
    puts the workspace back as a finished one does (`profile_workspace`), says so in one line
    on stderr and returns 128 + the signal's number."""
    params = Path(params).resolve()
    env = dict(os.environ, DVC_NO_ANALYTICS=os.environ.get("DVC_NO_ANALYTICS", "1"))
    # the stages' `python` must be this environment's, as `dvc` is, venv on PATH or not
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    cmd = [dvc_executable(), *repro_command(params, profile)[1:]]
    if profile == DEFAULT:  # nothing to put back; a signal still ends DVC's stage cleanly
        code, stopped = run_stoppable(cmd, env, params.parent)
        return (code if stopped is None else 128 + stopped), results_folder(params, profile)
    with profile_workspace(params, profile) as results:
        warnings = DvcWarnings(profile, _write_stderr)
        code, stopped = run_stoppable(cmd, env, params.parent, warnings.pump)
    if stopped is not None:
        name = signal.Signals(stopped).name
        print(
            f"error: repro --profile {profile} stopped by {name}: params.yaml, dvc.lock and "
            "git's index put back as they were",
            file=sys.stderr,
        )
        return 128 + stopped, results
    return code, results


def _write_stderr(data: bytes) -> None:
    sys.stderr.flush()
    sys.stderr.buffer.write(data)
    sys.stderr.buffer.flush()


class DvcWarnings:
    """The stderr of `dvc exp run` passed on as it comes (the stages' progress bars too), but
    for DVC's "No file hash info found for '<output>'. It won't be created." lines: outputs
    the profile's lock has no entry for yet (its first run), which DVC's checkout cannot
    restore and the stages then make. They are counted and said once, in one line."""

    LINE = re.compile(
        rb"^(?:\x1b\[[0-9;]*m)*WARNING(?:\x1b\[[0-9;]*m)*: No file hash info found for '.*'\. "
        rb"It won't be created\.\s*$"
    )
    HOLD = 4096  # bytes of a line that may be one of those kept back until its end

    def __init__(self, profile: str, write: Callable[[bytes], None]) -> None:
        self.profile, self.write = profile, write
        self.count, self._said, self._buffer = 0, 0, b""

    def pump(self, stream) -> None:
        """Read `stream` (a pipe) until it closes, passing it on."""
        while True:
            data = os.read(stream.fileno(), 65536)
            if not data:
                break
            self.feed(data)
        self.close()

    def feed(self, data: bytes) -> None:
        self._buffer += data
        while self._buffer:
            maybe = self._buffer[:1] in (b"W", b"\x1b")  # how those lines start
            end = self._buffer.find(b"\n")
            if maybe and end < 0 and len(self._buffer) < self.HOLD:
                return  # wait for the end of the line
            if maybe and end >= 0 and self.LINE.match(self._buffer[: end + 1]):
                self.count += 1
                self._buffer = self._buffer[end + 1 :]
                continue
            self._summary()
            cuts = [i for i in (self._buffer.find(b"\n"), self._buffer.find(b"\r")) if i >= 0]
            cut = min(cuts) + 1 if cuts else len(self._buffer)
            self.write(self._buffer[:cut])
            self._buffer = self._buffer[cut:]

    def close(self) -> None:
        if self._buffer:
            self.write(self._buffer)
            self._buffer = b""
        self._summary()

    def _summary(self) -> None:
        if self.count > self._said:
            n = self.count - self._said
            self.write(
                f"DVC: {n} outputs of profile {self.profile} have no entry in its lock yet "
                "(stages it has not run), so its checkout had nothing to restore for them "
                '("No file hash info found ... It won\'t be created."); the stages make '
                "them\n".encode()
            )
            self._said = self.count
