"""Past one machine: a shared MLflow tracking server and a DVC remote, both the real thing.

One user's clone of the suite (clone A) runs two real stages of its own dvc.yaml with the
smoke profile's settings written into its params.yaml: `objects@synthetic` (the data stage
whose outputs are `persist: true` folders, a cached manifest and a `cache: false` report) and
`pretrain_deco` (a tracked stage: an MLflow run with params, metrics and two artifacts), with
MLFLOW_TRACKING_URI pointing at a real `mlflow server` on 127.0.0.1. The suite's own
dvc.yaml rather than a toy one, because the two stages take well under a minute at that
size and the test then checks what a user's second machine really gets: clone A pushes
their outputs to a local-directory remote, a `git clone` of A (clone B) pulls them, and in
B `dvc status` finds nothing to run and `dvc repro` runs nothing, with every file
byte-identical to A's. The `cache: false` reports travel with git, not through the remote,
and data/<set>/timings/ (each object's seconds, kept outside the outputs on purpose:
l2g.pipeline.common.timing_path) stays on the machine that ran the stage.
"""

from __future__ import annotations

import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from l2g.cli import app
from l2g.params import load_params
from l2g.tracking.dashboard import ServerGroup
from tests.conftest import ROOT, tool_env, user_clone

STAGES = ("objects@synthetic", "pretrain_deco")
DATA = Path("data/profiles/smoke")
REPORTS = Path("reports/profiles/smoke")
GIT = ["git", "-c", "user.name=t", "-c", "user.email=t@t"]


def run(cmd: list[str], cwd: Path, **env: str) -> str:
    """`cmd` in `cwd` with the suite's tool environment plus `env`; its stdout, or an
    AssertionError with its output when it fails."""
    proc = subprocess.run(
        cmd, cwd=cwd, env={**tool_env(), **env}, capture_output=True, text=True, timeout=600
    )
    if proc.returncode != 0:
        raise AssertionError(
            f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stdout[-4000:]}\n"
            f"{proc.stderr[-4000:]}"
        )
    return proc.stdout


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def files_under(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path]]:
    """A real `mlflow server` (SQLite backend, artifacts proxied into a folder of its own,
    one worker) on a free port; yields its URL and artifact folder, stopped afterwards."""
    folder = tmp_path_factory.mktemp("server")
    url = f"http://127.0.0.1:{free_port()}"
    cmd = [
        sys.executable, "-m", "mlflow", "server",
        "--backend-store-uri", f"sqlite:///{folder / 'server.db'}",
        "--artifacts-destination", str(folder / "artifacts"),
        "--host", "127.0.0.1", "--port", url.rsplit(":", 1)[1], "--workers", "1",
    ]  # fmt: skip
    env = {**tool_env(), "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    env.pop("MLFLOW_TRACKING_URI", None)
    group = ServerGroup(cmd, env=env)
    try:
        group.wait_until_answers(f"{url}/health", timeout=120)
        yield url, folder / "artifacts"
    finally:
        group.stop()


@pytest.fixture(scope="module")
def clone_a(tmp_path_factory: pytest.TempPathFactory, server: tuple[str, Path]) -> Path:
    """A user's clone of the suite with the smoke profile's settings as its params.yaml,
    committed, and STAGES run by `dvc repro` against the tracking server."""
    repo = user_clone(tmp_path_factory.mktemp("a"))
    params = load_params(ROOT / "params.yaml", "smoke")
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    run([*GIT, "commit", "-qam", "smoke-sized params"], repo)
    run(["dvc", "repro", *STAGES], repo, MLFLOW_TRACKING_URI=server[0])
    return repo


@pytest.mark.slow
def test_a_stage_tracks_into_the_server_and_nothing_into_the_repo(
    clone_a: Path, server: tuple[str, Path]
) -> None:
    from mlflow.tracking import MlflowClient

    url, artifacts = server
    client = MlflowClient(tracking_uri=url)
    exp = client.get_experiment_by_name("main")
    assert exp is not None and exp.artifact_location.startswith("mlflow-artifacts:")
    runs = client.search_runs([exp.experiment_id], "attributes.run_name = 'pretrain-deco'")
    assert len(runs) == 1
    run_ = runs[0]
    assert run_.info.status == "FINISHED" and run_.data.tags["dvc_stage"] == "pretrain_deco"
    assert run_.data.params["pretrain.steps"] == "4" and run_.data.params["pretrain.shapes"] == "16"
    assert {"val_denoise", "val_view_match"} <= set(run_.data.metrics)
    logged = {a.path for folder in ("weights", "recording")
              for a in client.list_artifacts(run_.info.run_id, folder)}  # fmt: skip
    assert logged == {"weights/deco.pt", "recording/pretrain-deco.rrd"}
    weights = (clone_a / DATA / "pretrain" / "deco.pt").read_bytes()
    on_server = list(artifacts.rglob("weights/deco.pt"))  # in the server's own folder
    assert len(on_server) == 1 and on_server[0].read_bytes() == weights
    for local in ("mlflow.db", "mlartifacts", "mlruns"):
        assert not (clone_a / local).exists(), local


@pytest.mark.slow
def test_a_second_clone_pulls_the_outputs_and_has_nothing_to_run(
    clone_a: Path, tmp_path: Path
) -> None:
    remote = tmp_path / "remote"
    run(["dvc", "remote", "add", "-d", "shared", str(remote)], clone_a)
    run([*GIT, "add", "-A"], clone_a)  # dvc.lock, the reports and .dvc/config with the remote
    run([*GIT, "commit", "-qm", "ran objects@synthetic and pretrain_deco"], clone_a)
    run(["dvc", "push", *STAGES], clone_a)
    b = tmp_path / "b"
    run(["git", "clone", "-q", str(clone_a), str(b)], tmp_path)
    report = REPORTS / "data" / "objects-synthetic.json"  # cache: false: in git
    assert (b / report).read_bytes() == (clone_a / report).read_bytes()
    assert not (b / "data").exists()
    run(["dvc", "pull", *STAGES], b)
    assert "up to date" in run(["dvc", "status", *STAGES], b)
    outputs = {k: v for k, v in files_under(clone_a / DATA).items() if "/timings/" not in k}
    assert files_under(b / DATA) == outputs  # persist: true folders and cached files alike
    assert files_under(b / REPORTS) == files_under(clone_a / REPORTS)
    assert (clone_a / DATA / "synthetic" / "timings").is_dir()  # no output: stays on A
    out = run(["dvc", "repro", *STAGES], b)
    assert "Running stage" not in out and not (b / "mlflow.db").exists(), out
    assert files_under(b / DATA) == outputs


def test_a_sqlite_store_elsewhere_keeps_its_artifacts_beside_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from l2g.tracking.tracker import Tracker

    repo, shared = tmp_path / "repo", tmp_path / "shared"
    repo.mkdir()
    (repo / "dvc.yaml").write_text("stages: {}\n")
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{shared / 'runs.db'}")
    tracker = Tracker(root=repo)
    exp = tracker.client.get_experiment(tracker.experiment_id("main"))
    assert exp.artifact_location == (shared / "mlartifacts" / "main").as_uri()
    assert sorted(p.name for p in repo.iterdir()) == ["dvc.yaml"]


def test_ui_and_repro_name_a_server_instead_of_serving_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from l2g.repro import where_results_are

    url = f"http://127.0.0.1:{free_port()}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", url)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    out = CliRunner().invoke(app, ["ui", "--port", str(free_port())])
    assert out.exit_code == 2 and f"MLFLOW_TRACKING_URI={url} is a tracking server" in out.output
    assert any(f"dashboard:  {url}" in line for line in where_results_are(tmp_path))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dvc.yaml"]
