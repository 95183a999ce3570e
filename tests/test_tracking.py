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
