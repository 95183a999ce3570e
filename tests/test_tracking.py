"""The MLflow store under concurrency, a run's end status and its provenance: the commit tag says
"+changes" only for a change of code, never for the params DVC writes (l2g.tracking.tracker),
also in a profile's runs made from a pristine clone."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from l2g.tracking.tracker import MetricWindow, Tracker, ended, git_commit, params_file_hash
from tests.conftest import SMOKE_REPORTS, run

os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")


def _status(tracker: Tracker, run_id: str) -> str:
    return tracker.client.get_run(run_id).info.status


def test_processes_starting_together_on_a_fresh_store_all_succeed(tmp_path: Path) -> None:
    (tmp_path / "dvc.yaml").write_text("")
    script = textwrap.dedent(
        """
        import os, sys
        from l2g.tracking.tracker import Tracker
        tracker = Tracker(root=sys.argv[1])
        run = tracker.start("main", f"race-{os.getpid()}", {"x": 1})
        tracker.finish(run)
        """
    )
    env = dict(os.environ, MLFLOW_DISABLE_TELEMETRY="true")
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", script, str(tmp_path)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        for _ in range(3)
    ]
    outcomes = [(p.wait(timeout=300), p.stderr.read()[-2000:]) for p in procs]
    assert [code for code, _ in outcomes] == [0, 0, 0], outcomes
    tracker = Tracker(root=tmp_path)
    runs = tracker.client.search_runs([tracker.experiment_id("main")])
    assert len(runs) == 3 and {r.info.status for r in runs} == {"FINISHED"}


@pytest.mark.parametrize(
    ("error", "status"), [(None, "FINISHED"), (ValueError, "FAILED"), (KeyboardInterrupt, "KILLED")]
)
def test_a_run_ends_finished_failed_or_killed(tmp_path: Path, error, status) -> None:
    tracker = Tracker(uri=f"sqlite:///{tmp_path / 'mlflow.db'}", root=tmp_path)
    run_id = tracker.start("main", "r", {})
    try:
        with ended(tracker, run_id):
            assert _status(tracker, run_id) == "RUNNING"
            if error is not None:
                raise error("stop")
    except (ValueError, KeyboardInterrupt) as err:
        assert isinstance(err, error)  # the error goes on up
    assert _status(tracker, run_id) == status


def test_a_terminated_process_marks_its_run_killed(tmp_path: Path) -> None:
    (tmp_path / "dvc.yaml").write_text("")
    script = textwrap.dedent(
        """
        import sys, time
        from l2g.tracking.tracker import Tracker, ended
        tracker = Tracker(root=sys.argv[1])
        run = tracker.start("main", "long", {})
        print(run, flush=True)
        with ended(tracker, run):
            time.sleep(120)
        """
    )
    env = dict(os.environ, MLFLOW_DISABLE_TELEMETRY="true")
    proc = subprocess.Popen([sys.executable, "-c", script, str(tmp_path)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    run_id = proc.stdout.readline().strip()
    time.sleep(0.5)  # inside the block
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) != 0
    assert _status(Tracker(root=tmp_path), run_id) == "KILLED"


def test_the_metric_window_survives_a_checkpoint() -> None:
    window = MetricWindow()
    window.add({"loss": 1.0})
    window.add({"loss": 3.0, "acc": 0.5})
    again = MetricWindow.from_state(window.state())
    assert again.flush() == window.flush() == {"loss": 2.0, "acc": 0.5}


# ---------------------------------------------------------------- the store's faults
# Each case in the class it must fall in: a store that cannot be used is a TrackingError (a
# settings error, one line naming the store) within seconds; one that fails once a run logs
# stops that logging with one warning line and the work goes on.


@pytest.fixture(scope="module")
def made_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An MLflow SQLite store made once (its tables take seconds to create)."""
    folder = tmp_path_factory.mktemp("store")
    Tracker(uri=f"sqlite:///{folder / 'mlflow.db'}", root=folder)
    return folder / "mlflow.db"


@pytest.fixture
def store(made_store: Path, tmp_path: Path) -> str:
    """A copy of that store for one test: its URI."""
    import shutil

    shutil.copy(made_store, tmp_path / "mlflow.db")
    return f"sqlite:///{tmp_path / 'mlflow.db'}"


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _refused(uri: str, match: str, seconds: float = 8.0, root: Path | None = None) -> str:
    from l2g.config import ConfigError
    from l2g.tracking.tracker import TrackingError

    start = time.monotonic()
    with pytest.raises(TrackingError, match=match) as caught:
        Tracker(uri=uri, root=root)
    message = str(caught.value)
    assert isinstance(caught.value, ConfigError) and "\n" not in message and uri in message
    assert time.monotonic() - start < seconds
    return message


def test_an_unknown_kind_of_store_is_one_line(tmp_path: Path) -> None:
    _refused("foo://somewhere", r"unknown kind of store 'foo'", root=tmp_path)


@pytest.mark.parametrize("damage", ["random bytes", "truncated"])
def test_a_damaged_sqlite_store_is_one_line(tmp_path: Path, store: str, damage: str) -> None:
    db, uri = tmp_path / "mlflow.db", store
    if damage == "random bytes":
        db.write_bytes(np.random.default_rng(0).bytes(200_000))
        _refused(uri, r"is not an SQLite database", root=tmp_path)
        return
    tracker = Tracker(uri=uri, root=tmp_path)
    tracker.finish(tracker.start("main", "r", {"a": 1}))
    data = db.read_bytes()
    db.write_bytes(data[: len(data) // 2])
    _refused(uri, r"mlflow.db is truncated \(", root=tmp_path)


def test_a_server_that_does_not_answer_is_one_line_within_seconds(tmp_path, monkeypatch) -> None:
    import socket

    import l2g.tracking.tracker as TR

    _refused(f"http://127.0.0.1:{_free_port()}", r"no answer from the tracking server", 8)
    monkeypatch.setattr(TR, "PROBE_TIMEOUT", 1.0)
    with socket.socket() as silent:  # accepts connections, never answers
        silent.bind(("127.0.0.1", 0))
        silent.listen()
        uri = f"http://127.0.0.1:{silent.getsockname()[1]}"
        _refused(uri, r"no answer from the tracking server within 1 s \(timed out", 4)


def test_a_full_disk_when_a_run_starts_is_one_line(tmp_path, store, monkeypatch) -> None:
    import sqlite3

    from l2g.tracking.tracker import TrackingError

    tracker = Tracker(uri=store, root=tmp_path)

    def full(*args, **kwargs):
        raise sqlite3.OperationalError("database or disk is full")

    monkeypatch.setattr(tracker.client, "create_run", full)
    with pytest.raises(TrackingError, match=r"mlflow.db: the disk is full$"):
        tracker.start("main", "r", {})


def test_a_store_dying_mid_run_stops_the_logging_not_the_work(tmp_path, store, monkeypatch,
                                                              capsys):  # fmt: skip
    tracker = Tracker(uri=store, root=tmp_path)
    run_id = tracker.start("main", "r", {"a": 1})
    tracker.log_metrics(run_id, {"loss": 1.0}, 1)
    calls = []

    def dead(*args, **kwargs):
        calls.append(1)
        raise ConnectionError("Connection refused")

    monkeypatch.setattr(tracker.client, "log_batch", dead)
    monkeypatch.setattr(tracker.client, "log_artifact", dead)
    monkeypatch.setattr(tracker.client, "set_terminated", dead)
    with ended(tracker, run_id):
        for step in range(2, 50):
            tracker.log_metrics(run_id, {"loss": 1.0 / step}, step)
        tracker.log_artifact(run_id, tmp_path / "mlflow.db", "x")
    assert len(calls) == 1 and tracker.failed == "Connection refused"
    (line,) = [x for x in capsys.readouterr().err.splitlines() if x.startswith("warning")]
    assert line.startswith("warning: tracking store sqlite:///") and "at step 2 " in line


def test_a_hung_server_mid_run_costs_one_bounded_wait(tmp_path, store, monkeypatch, capsys):
    """A server that stops answering: with request timeouts (l2g.tracking.tracker's
    HTTP_SETTINGS, small here) one call waits, then the logging stops."""
    import socket

    from mlflow.tracking import MlflowClient

    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_TIMEOUT", "1")
    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "0")
    tracker = Tracker(uri=store, root=tmp_path)
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen()
        tracker.client = MlflowClient(f"http://127.0.0.1:{silent.getsockname()[1]}")
        start = time.monotonic()
        for step in range(1, 20):
            tracker.log_metrics("run", {"loss": 1.0}, step)
        assert time.monotonic() - start < 10 and tracker.failed is not None
    assert capsys.readouterr().err.count("warning: tracking store") == 1


def test_the_cli_names_a_store_it_cannot_use_in_one_line(tmp_path, monkeypatch) -> None:
    from typer.testing import CliRunner

    from l2g.cli import app
    from tests.test_train import tiny_data

    data = tiny_data.__wrapped__(tmp_path)
    mine = tmp_path / "mine.yaml"
    mine.write_text("profile: mine\npaths: {data: data/profiles/mine, reports: "
                    "reports/profiles/mine}\ntrain: {steps: 400}\n")  # fmt: skip
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "foo://nowhere")
    root = Path(__file__).resolve().parents[1]
    args = ["train", "l2g", "--params", str(root / "params.yaml"), "--profile", str(mine)]
    out = CliRunner().invoke(app, [*args, "--data-root", str(data), "--reports-root",
                                   str(tmp_path / "reports")])  # fmt: skip
    assert out.exit_code == 2, out.output
    assert out.output.strip() == (
        "error: tracking store foo://nowhere: unknown kind of store 'foo' (sqlite:///FILE, "
        "http(s)://HOST:PORT, or a database URI): set MLFLOW_TRACKING_URI"
    )


# --- provenance ------------------------------------------------------------------------------


def _git(repo: Path, *args: str) -> str:
    return run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], repo).stdout.strip()


def test_the_commit_tag_says_changes_for_code_only(tmp_path: Path) -> None:
    repo = tmp_path / "repo"
    (repo / "l2g").mkdir(parents=True)
    (repo / "reports").mkdir()
    for name, text in {
        "l2g/a.py": "x = 1\n",
        "params.yaml": "train:\n  steps: 800\n",
        "dvc.lock": "schema: '2.0'\n",
        "reports/tables.md": "old\n",
    }.items():
        (repo / name).write_text(text)  # fmt: skip
    _git(repo, "init", "-q")
    _git(repo, "add", "-A")
    _git(repo, "commit", "-qm", "c")
    head = _git(repo, "rev-parse", "--short", "HEAD")
    assert git_commit(repo) == head
    before = params_file_hash(repo)
    (repo / "params.yaml").write_text("train:\n  steps: 12\n")  # what `dvc exp run -S` does
    (repo / "dvc.lock").write_text("schema: '2.0'\nstages: {}\n")
    (repo / "reports" / "tables.md").write_text("new\n")
    assert git_commit(repo) == head and git_commit(repo / "l2g") == head
    assert params_file_hash(repo / "l2g") != before  # the params are recorded as params
    tracker = Tracker(uri=f"sqlite:///{tmp_path / 'mlflow.db'}", root=repo)
    tags = tracker.client.get_run(tracker.start("main", "r", {})).data.tags
    assert tags["git_commit"] == head and tags["params_yaml_hash"] == params_file_hash(repo)
    (repo / "l2g" / "a.py").write_text("x = 2\n")  # a change of code
    assert git_commit(repo) == f"{head}+changes" == git_commit(repo / "l2g")
    assert git_commit(tmp_path) == "unknown"


def test_a_profile_run_from_a_pristine_clone_is_tagged_with_its_commit(smoke_repo: Path) -> None:
    """The smoke chain ran by `l2g-exp repro --profile smoke` (its params.yaml rewritten by
    `dvc exp run` for the run): every MLflow run, tables.md and claims.md name the clone's
    commit without "+changes", and the params each run read are recorded by their hash."""
    from mlflow.tracking import MlflowClient

    head = _git(smoke_repo, "rev-parse", "--short", "HEAD")
    client = MlflowClient(tracking_uri=f"sqlite:///{smoke_repo / 'mlflow.db'}")
    runs = [r for e in client.search_experiments() for r in client.search_runs([e.experiment_id])]
    assert len(runs) >= 20
    assert {r.data.tags["git_commit"] for r in runs} == {head}
    kept = (smoke_repo / SMOKE_REPORTS / "params.yaml").read_bytes()  # the experiment's params
    import hashlib

    assert {r.data.tags["params_yaml_hash"] for r in runs} == {
        hashlib.sha256(kept).hexdigest()[:12]
    }
    for name in ("tables.md", "claims.md"):
        text = (smoke_repo / SMOKE_REPORTS / name).read_text()
        assert f"commit `{head}`" in text and "+changes" not in text, name
