"""MLflow tracking in one place (DESIGN.md, "Tracking").

The store is `sqlite:///<repo root>/mlflow.db` with artifacts under `<repo root>/mlartifacts/`,
both absolute, found from the repository root, so that runs made by `dvc exp run` in DVC's
temporary copies (.dvc/tmp/exps/...) land in the repository's own store. MLFLOW_TRACKING_URI
points it anywhere else, for every stage and command alike: another SQLite file (its artifacts
in mlartifacts/ beside it) or a tracking server (`http://host:5000`, for several machines or
parallel queues: SQLite serialises writers), whose experiments keep their artifacts wherever
the server's artifact root is (nothing is written under the repository).

Runs are written through `MlflowClient` with explicit run ids, never through the global
"active run", so a training run interrupted and resumed continues the same MLflow run.

A new SQLite store is created (and an old one migrated) by one process at a time, under a
lock file beside it (mlflow.db.lock): processes that start together on a fresh store (three
trainings at once) otherwise race on its schema and all fail. A run's work is the block of
`ended(tracker, run_id)`: the run is marked FINISHED when the block ends, FAILED when it ends
by an error, KILLED by Ctrl-C or SIGTERM, never left RUNNING (a kill -9 cannot be caught: that
run stays RUNNING until it is resumed, and a resumed training reopens the same run).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import signal
import subprocess
import sys
import threading
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from l2g.errors import ConfigError
from l2g.paths import repo_root

EXPERIMENTS = ("main", "ablation", "robustness", "fractions", "timing", "budget")  # one per study
# MLflow 3 marks an experiment's kind with this tag (its UI's kind selector writes it); without
# it, a UI that goes by the tag infers one and may open the GenAI pages (traces, evaluations).
EXPERIMENT_KIND_TAG = "mlflow.experimentKind"
EXPERIMENT_KIND = "custom_model_development"  # the UI's "Machine learning" / model training


class MetricWindow:
    """Step values averaged over a logging window: `add` each step's, `flush` the window's
    means (NaN steps skipped, a metric without a finite value left out) and start again."""

    def __init__(self) -> None:
        self._values: dict[str, list[float]] = {}

    def add(self, values: Mapping[str, float]) -> None:
        for k, v in values.items():
            self._values.setdefault(k, []).append(v)

    def flush(self) -> dict[str, float]:
        import numpy as np

        row = {k: float(np.nanmean(v)) for k, v in self._values.items() if np.isfinite(v).any()}
        self._values = {}
        return row

    def state(self) -> dict[str, list[float]]:
        """The values added since the last flush (a checkpoint keeps them)."""
        return {k: list(v) for k, v in self._values.items()}

    @classmethod
    def from_state(cls, state: Mapping[str, Sequence[float]]) -> MetricWindow:
        window = cls()
        window._values = {k: [float(x) for x in v] for k, v in state.items()}
        return window


def tracking_uri(root: str | Path | None = None) -> str:
    """$MLFLOW_TRACKING_URI, else the project's SQLite store under the repository root."""
    env = os.environ.get("MLFLOW_TRACKING_URI")
    if env:
        return env
    return f"sqlite:///{repo_root(root) / 'mlflow.db'}"


def local_store(uri: str) -> Path | None:
    """The SQLite file of a `sqlite:///` tracking URI; None for a server or any other store."""
    return Path(uri.removeprefix("sqlite:///")) if uri.startswith("sqlite:///") else None


def artifact_root(root: str | Path | None = None, uri: str | None = None) -> Path | None:
    """Where a local store's artifacts go: mlartifacts/ beside its SQLite file (the repository
    root for the project's own store). None for a server: its own artifact root holds them."""
    db = local_store(uri or tracking_uri(root))
    return None if db is None else db.parent / "mlartifacts"


# What DVC and the pipeline write into a checkout, which is not a change of its code: the
# results (reports/, the workspace's dvc.lock) and params.yaml, which `dvc exp run -S` rewrites
# for every experiment (a profile run included) and puts back after it. A run's params are
# recorded as its params (and `params_yaml_hash`), not as "+changes".
NOT_CODE = ("reports", "dvc.lock", "params.yaml")


def git_commit(cwd: str | Path | None = None) -> str:
    """The short commit of the repository at cwd, "+changes" when tracked files other than
    NOT_CODE differ from it; "unknown" outside git."""
    cwd = Path(cwd or Path.cwd())
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=cwd,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ":(top)"]
            + [f":(top,exclude){path}" for path in NOT_CODE],
            cwd=cwd,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+changes" if dirty else "")


def params_file_hash(root: str | Path | None = None) -> str:
    """A short hash of the params.yaml a run read (the repository root's: the one `dvc exp
    run` rewrites for an experiment), "-" where there is none."""
    path = repo_root(root) / "params.yaml"
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()[:12]
    except OSError:
        return "-"


def params_hash(params: Mapping[str, Any]) -> str:
    """A short stable hash of a params mapping."""
    blob = json.dumps(params, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def flatten(params: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """{"train": {"lr": 1e-4}} -> {"train.lr": "0.0001"}, lists as JSON."""
    out: dict[str, str] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, f"{name}."))
        else:
            out[name] = json.dumps(value) if isinstance(value, (list, tuple)) else str(value)
    return out


class TrackingError(ConfigError):
    """The tracking store (MLFLOW_TRACKING_URI, else the project's mlflow.db) cannot be used:
    an unknown kind of URI, a server that does not answer, a damaged SQLite file, a full
    disk. A setting to fix: printed as one line naming the store."""


# The stores MLflow's client opens (SQLAlchemy databases, a server, a folder of files).
SCHEMES = ("sqlite", "http", "https", "file", "postgresql", "mysql", "mssql", "databricks")
PROBE_TIMEOUT = 5.0  # s: a tracking server that has not answered by then is not there
# A tracking server's requests, where the environment does not say otherwise: MLflow's own
# defaults (a 120 s timeout, 7 retries) retry a dead server for minutes, on every call.
HTTP_SETTINGS = {
    "MLFLOW_HTTP_REQUEST_TIMEOUT": "10",
    "MLFLOW_HTTP_REQUEST_MAX_RETRIES": "2",
    "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR": "1",
}


def _reason(err: BaseException) -> str:
    """What went wrong with a store, in a few words (the first line of a long error)."""
    text = " ".join(str(err).split("\n")[0].split()) or type(err).__name__
    known = {
        "file is not a database": "not an SQLite database (damaged, or another file)",
        "malformed": "a damaged SQLite database (truncated or overwritten)",
        "disk is full": "the disk is full",
        "No space left": "the disk is full",
        "readonly database": "a read-only file",
    }
    found = next((said for key, said in known.items() if key in text), None)
    return found or text[:200]


def check_store(uri: str) -> None:
    """Refuse (TrackingError, within PROBE_TIMEOUT seconds) a store MLflow would fail on
    later or retry for minutes: an unknown scheme, a server that does not answer, an SQLite
    file that is not one or is truncated."""
    scheme = urllib.parse.urlparse(uri).scheme.split("+")[0].lower()
    if scheme and scheme not in SCHEMES:  # none: a folder, MLflow's file store
        raise TrackingError(
            f"tracking store {uri}: unknown kind of store {scheme or uri!r} (sqlite:///FILE, "
            "http(s)://HOST:PORT, or a database URI): set MLFLOW_TRACKING_URI"
        )
    db = local_store(uri)
    if db is not None and db.is_file():
        _check_sqlite_file(db, uri)
    if scheme in ("http", "https"):
        try:
            urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=PROBE_TIMEOUT).close()
        except urllib.error.HTTPError:
            pass  # it answered
        except (OSError, ValueError) as err:
            reason = getattr(err, "reason", err)
            raise TrackingError(
                f"tracking store {uri}: no answer from the tracking server within "
                f"{PROBE_TIMEOUT:g} s ({_reason(reason)}): start it, or set MLFLOW_TRACKING_URI"
            ) from None


def _check_sqlite_file(db: Path, uri: str) -> None:
    """SQLite's header: its magic string, and the file at least as long as the database
    size it records (where that size is valid: the change counter it was written with)."""
    with open(db, "rb") as handle:
        head = handle.read(100)
    if not head:
        return  # an empty file: SQLite makes a new database in it
    if len(head) < 100 or not head.startswith(b"SQLite format 3\x00"):
        raise TrackingError(
            f"tracking store {uri}: {db} is not an SQLite database (damaged, or another "
            "file): move it away (a new store is made) or set MLFLOW_TRACKING_URI"
        )
    page = int.from_bytes(head[16:18], "big")
    page = 65536 if page == 1 else page
    pages = int.from_bytes(head[28:32], "big")
    size = db.stat().st_size
    if pages and head[24:28] == head[92:96] and size < pages * page:
        raise TrackingError(
            f"tracking store {uri}: {db} is truncated ({size:,} of its {pages * page:,} "
            "bytes): restore it from a copy or move it away (a new store is made)"
        )


class Tracker:
    """One MLflow store: experiments by study name, runs by id. Opening checks the store
    (`check_store`, then one query): a store that cannot be used is a TrackingError naming it.
    A store that fails once a run is logging (a server that died, a disk that filled) stops
    that process's logging with one warning line; the work goes on (`failed`)."""

    def __init__(self, uri: str | None = None, root: str | Path | None = None) -> None:
        os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
        self.root = repo_root(root)
        self.uri = uri or tracking_uri(self.root)
        self.failed: str | None = None  # why logging stopped, once it has
        check_store(self.uri)
        if self.uri.split("://", 1)[0].lower() in ("http", "https"):
            for key, value in HTTP_SETTINGS.items():
                os.environ.setdefault(key, value)
        from mlflow.tracking import MlflowClient

        db = local_store(self.uri)
        try:
            if db is None:
                self.client = MlflowClient(tracking_uri=self.uri)
                self.client.search_experiments(max_results=1)
                return
            db.parent.mkdir(parents=True, exist_ok=True)
            with open(db.with_name(db.name + ".lock"), "a") as lock:
                fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
                self.client = MlflowClient(tracking_uri=self.uri)  # creates or migrates it
                self.client.search_experiments(max_results=1)
        except Exception as err:
            raise TrackingError(f"tracking store {self.uri}: {_reason(err)}") from None

    def _stop_logging(self, err: BaseException, what: str) -> None:
        """A store that failed mid-run: say so once; the calls that follow log nothing."""
        self.failed = _reason(err)
        print(
            f"warning: tracking store {self.uri} failed {what} ({self.failed}): this "
            "process's MLflow logging stopped; the work goes on (its results are in its files)",
            file=sys.stderr,
        )

    def experiment_id(self, study: str) -> str:
        """The id of the study's experiment, created as a model-training experiment
        (EXPERIMENT_KIND) with its artifacts under the store's mlartifacts/ (a server: under the
        server's artifact root); an existing one without a kind gets the tag."""
        if study not in EXPERIMENTS:
            raise ValueError(f"unknown study {study!r}; expected one of {EXPERIMENTS}")
        found = self.client.get_experiment_by_name(study)
        if found is not None:
            if EXPERIMENT_KIND_TAG not in found.tags:
                self.client.set_experiment_tag(
                    found.experiment_id, EXPERIMENT_KIND_TAG, EXPERIMENT_KIND
                )
            return found.experiment_id
        folder = artifact_root(self.root, self.uri)
        location = None if folder is None else (folder / study).as_uri()
        return self.client.create_experiment(
            study, artifact_location=location, tags={EXPERIMENT_KIND_TAG: EXPERIMENT_KIND}
        )

    def start(
        self,
        study: str,
        run_name: str,
        tags: Mapping[str, Any],
        params: Mapping[str, Any] | None = None,
        run_id: str | None = None,
    ) -> str:
        """A new run (or the existing `run_id`, reopened) with tags and flattened params;
        returns its id. Tags always include git_commit (the code's commit), params_yaml_hash
        (the params.yaml the run read) and dvc_exp_name."""
        from mlflow.entities import Param, RunTag

        all_tags = {
            "git_commit": git_commit(self.root),
            "params_yaml_hash": params_file_hash(self.root),
            "dvc_exp_name": os.environ.get("DVC_EXP_NAME", ""),
            **{k: str(v) for k, v in tags.items()},
        }
        if self.failed is not None:
            raise TrackingError(f"tracking store {self.uri}: {self.failed}")
        if run_id is not None:
            try:
                self.client.update_run(run_id, status="RUNNING")
                return run_id
            except Exception:  # a run from another store: start a fresh one
                pass
        try:
            run = self.client.create_run(
                self.experiment_id(study), run_name=run_name, tags=all_tags
            )
            run_id = run.info.run_id
            if params:
                flat = [Param(k, v[:6000]) for k, v in flatten(params).items()]
                for i in range(0, len(flat), 100):
                    self.client.log_batch(run_id, params=flat[i : i + 100])
            self.client.log_batch(run_id, tags=[RunTag("mlflow.runName", run_name)])
        except Exception as err:  # before the work: fail cleanly, naming the store
            raise TrackingError(f"tracking store {self.uri}: {_reason(err)}") from None
        return run_id

    def log_metrics(self, run_id: str, values: Mapping[str, float], step: int = 0) -> None:
        """Finite values only; names may contain letters, digits, _ - . / and spaces. A store
        that fails here stops the logging (`_stop_logging`), not the work."""
        import math
        import time

        from mlflow.entities import Metric

        if self.failed is not None:
            return
        now = int(time.time() * 1000)
        metrics = [
            Metric(k, float(v), now, step)
            for k, v in values.items()
            if v is not None and math.isfinite(float(v))
        ]
        try:
            for i in range(0, len(metrics), 500):
                self.client.log_batch(run_id, metrics=metrics[i : i + 500])
        except Exception as err:
            self._stop_logging(err, f"logging metrics at step {step}")

    def log_artifact(self, run_id: str, path: str | Path, folder: str | None = None) -> None:
        if self.failed is not None:
            return
        try:
            self.client.log_artifact(run_id, str(path), folder)
        except Exception as err:
            self._stop_logging(err, f"storing {Path(path).name}")

    def finish(self, run_id: str, status: str = "FINISHED") -> None:
        if self.failed is None:
            self.client.set_terminated(run_id, status=status)


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM raises KeyboardInterrupt inside the block (main thread, default handler only),
    so a terminated process unwinds like one stopped with Ctrl-C."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGTERM)
    if previous is not signal.SIG_DFL:
        yield
        return

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def ended(tracker: Tracker | None, *run_ids: str | None) -> Iterator[None]:
    """The block that the runs' work is: when it ends, each run is marked FINISHED; KILLED when
    it ends by Ctrl-C or SIGTERM; FAILED when by any other error (which goes on up). No-op
    without a tracker or a run."""
    ids = [r for r in run_ids if r]
    if tracker is None or not ids:
        yield
        return
    status = "FAILED"
    try:
        with _sigterm_as_interrupt():
            yield
        status = "FINISHED"
    except KeyboardInterrupt:
        status = "KILLED"
        raise
    finally:
        for run_id in ids:
            with contextlib.suppress(Exception):  # the error that ended the block matters more
                tracker.finish(run_id, status)
