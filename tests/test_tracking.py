"""The MLflow store under concurrency and a run's end status (l2g.tracking.tracker)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from l2g.tracking.tracker import MetricWindow, Tracker, ended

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
