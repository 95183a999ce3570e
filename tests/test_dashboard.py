"""`l2g-exp ui` and the store it shows: experiments of the model-training kind, a taken port
or one browsers refuse refused at once, no start outside a checkout without a named store, the
server's whole process group stopped, and the dashboard itself driven in headless Chromium
with a fresh profile over a store made here: the printed address shows the runs table."""

from __future__ import annotations

import os
import queue
import re
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from l2g.tracking.dashboard import (
    BROWSER_BLOCKED_PORTS,
    START_TIMEOUT_S,
    WORKFLOW,
    DashboardError,
    ServerGroup,
    check_port_free,
    first_page,
    store_uri,
)
from l2g.tracking.tracker import EXPERIMENT_KIND, EXPERIMENT_KIND_TAG, Tracker

CHROMIUM = "/usr/bin/chromium"
# The machine's network is closed: nothing that would reach out (updates, sync, QUIC).
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def cli_env(**extra: str) -> dict[str, str]:
    env = dict(os.environ, MLFLOW_DISABLE_TELEMETRY="true", DO_NOT_TRACK="true", **extra)
    env.pop("MLFLOW_TRACKING_URI", None)
    return env


def l2g_exp() -> str:
    beside = Path(sys.executable).parent / "l2g-exp"
    return str(beside) if beside.exists() else shutil.which("l2g-exp") or "l2g-exp"


def processes() -> list[tuple[int, int, int, str]]:
    """(pid, ppid, pgid, command line) of every process that has not exited, from ps (a
    zombie, exited and waiting for its parent to reap it, is left out). -ww: the whole
    command line, not cut at a terminal's width (a longer checkout path pushed
    "huey_consumer" past the cut)."""
    out = subprocess.run(
        ["ps", "-ww", "-eo", "pid=,ppid=,pgid=,stat=,args="],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    rows = []
    for line in out.splitlines():
        pid, ppid, pgid, stat, args = line.split(None, 4)
        if not stat.startswith("Z"):
            rows.append((int(pid), int(ppid), int(pgid), args))
    return rows


def group_members(pgid: int) -> dict[int, str]:
    return {pid: args for pid, _, group, args in processes() if group == pgid}


def pid_alive(pid: int) -> bool:
    return any(row[0] == pid for row in processes())


# --- the experiments' kind ----------------------------------------------------------------


def test_a_new_study_experiment_is_a_model_training_experiment(tmp_path: Path):
    tracker = Tracker(uri=f"sqlite:///{tmp_path / 'mlflow.db'}", root=tmp_path)
    experiment = tracker.client.get_experiment(tracker.experiment_id("main"))
    assert experiment.tags[EXPERIMENT_KIND_TAG] == EXPERIMENT_KIND == "custom_model_development"


def test_an_existing_experiment_gets_the_kind_only_where_it_has_none(tmp_path: Path):
    tracker = Tracker(uri=f"sqlite:///{tmp_path / 'mlflow.db'}", root=tmp_path)
    bare = tracker.client.create_experiment("ablation")
    chosen = tracker.client.create_experiment("timing", tags={EXPERIMENT_KIND_TAG: "finetuning"})
    assert tracker.experiment_id("ablation") == bare
    assert tracker.experiment_id("timing") == chosen
    assert tracker.client.get_experiment(bare).tags[EXPERIMENT_KIND_TAG] == EXPERIMENT_KIND
    assert tracker.client.get_experiment(chosen).tags[EXPERIMENT_KIND_TAG] == "finetuning"


# --- the port and the server's process group ---------------------------------------------


def test_ui_on_a_taken_port_fails_at_once_with_one_line(tmp_path: Path):
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    port = free_port()
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", port))
        taken.listen()
        started = time.monotonic()
        out = subprocess.run(
            [l2g_exp(), "ui", "--port", str(port)],
            cwd=tmp_path,
            env=cli_env(),
            capture_output=True,
            text=True,
            timeout=60,
        )
        elapsed = time.monotonic() - started
    assert out.returncode == 2, out
    assert out.stderr.count("\n") == 1, out.stderr
    assert f"port {port} on 127.0.0.1 is already in use" in out.stderr
    assert "--port" in out.stderr and "open http" not in out.stdout
    assert elapsed < 15, f"refusing a taken port took {elapsed:.1f} s"
    assert not (tmp_path / "mlflow.db").exists()  # no server was started


def ui_fails(cwd: Path, *args: str, **env: str) -> str:
    """`l2g-exp ui ARGS` in `cwd`: exit code 2, one line on stderr (returned), no URL."""
    out = subprocess.run(
        [l2g_exp(), "ui", *args], cwd=cwd, env={**cli_env(), **env}, capture_output=True,
        text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 2, out
    assert out.stderr.count("\n") == 1 and out.stderr.startswith("error: "), out.stderr
    assert "open http" not in out.stdout
    return out.stderr


def test_ui_outside_a_checkout_without_a_store_is_refused_and_creates_nothing(tmp_path: Path):
    line = ui_fails(tmp_path, "--port", str(free_port()))
    assert "not in a checkout" in line and "--store" in line
    line = ui_fails(tmp_path, "--store", str(tmp_path / "none.db"))
    assert f"--store {tmp_path / 'none.db'}: no such file" in line
    line = ui_fails(tmp_path, MLFLOW_TRACKING_URI=f"sqlite:///{tmp_path / 'gone.db'}")
    assert "gone.db" in line and "no such file" in line
    assert sorted(tmp_path.iterdir()) == []  # no mlflow.db, no mlartifacts/


def test_ui_on_a_port_browsers_refuse_fails_at_once(tmp_path: Path):
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    for port in (5060, 5061, 6000):
        line = ui_fails(tmp_path, "--port", str(port))
        assert f"--port {port}: browsers refuse that port" in line
    assert not (tmp_path / "mlflow.db").exists()


def test_the_store_is_the_one_named_else_the_checkouts(tmp_path: Path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    repo = tmp_path / "repo"
    (repo / "sub").mkdir(parents=True)
    (repo / "dvc.yaml").write_text("stages: {}\n")
    assert store_uri(None, repo / "sub") == f"sqlite:///{repo.resolve() / 'mlflow.db'}"
    mine = tmp_path / "mine.db"
    mine.write_bytes(b"")
    assert store_uri(mine, tmp_path) == f"sqlite:///{mine.resolve()}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:5000")
    with pytest.raises(DashboardError, match="is a tracking server"):
        store_uri(None, repo)


def test_the_printed_address_opens_the_main_runs_in_the_model_training_view(tmp_path: Path):
    repo = tmp_path / "repo"
    repo.mkdir()
    url = "http://127.0.0.1:5000"
    uri = f"sqlite:///{repo / 'mlflow.db'}"
    assert first_page(url, uri) == f"{url}/#/experiments?{WORKFLOW}"  # no store yet
    tracker = Tracker(uri=uri, root=repo)
    tracker.experiment_id("ablation")
    main = tracker.experiment_id("main")
    assert first_page(url, uri) == f"{url}/#/experiments/{main}/runs?workflowType=machine_learning"


def test_check_port_free_accepts_a_free_port_and_names_a_bad_host():
    check_port_free("127.0.0.1", free_port())
    with pytest.raises(DashboardError, match="--host no-such-host.invalid"):
        check_port_free("no-such-host.invalid", free_port())


def fake_server(tmp_path: Path, body: str) -> list[str]:
    script = tmp_path / "fake_server.py"
    script.write_text(textwrap.dedent(body))
    return [sys.executable, "-u", str(script)]


def test_a_server_that_never_answers_is_reported_with_its_output_and_stopped(tmp_path: Path):
    cmd = fake_server(
        tmp_path,
        """
        import subprocess, sys, time
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(300)"])
        for i in range(3):
            print(f"booting step {i}")
        print(f"child {child.pid}")
        time.sleep(300)
        """,
    )
    server = ServerGroup(cmd)
    try:
        with pytest.raises(DashboardError) as err:
            server.wait_until_answers(f"http://127.0.0.1:{free_port()}/health", timeout=2)
        assert "did not answer" in str(err.value) and "booting step 2" in str(err.value)
        child = int(next(line for line in server.tail if line.startswith("child")).split()[1])
        assert pid_alive(child)
    finally:
        server.stop(grace=5)
    assert not server.alive() and not group_members(server.pgid) and not pid_alive(child)


def test_a_server_that_exits_before_answering_is_reported_at_once(tmp_path: Path):
    cmd = fake_server(tmp_path, 'import sys\nprint("cannot open the store")\nsys.exit(3)\n')
    server = ServerGroup(cmd)
    started = time.monotonic()
    with pytest.raises(DashboardError, match="exited with code 3") as err:
        server.wait_until_answers(f"http://127.0.0.1:{free_port()}/health", timeout=60)
    assert "cannot open the store" in str(err.value)
    assert time.monotonic() - started < 10
    server.stop()


def test_stop_kills_a_group_member_that_ignores_sigterm(tmp_path: Path):
    cmd = fake_server(
        tmp_path,
        """
        import signal, subprocess, sys, time
        stubborn = "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); " \\
            "print('ignoring', flush=True); time.sleep(300)"
        child = subprocess.Popen([sys.executable, "-c", stubborn])
        time.sleep(300)
        """,
    )
    server = ServerGroup(cmd)
    deadline = time.monotonic() + 20
    while "ignoring" not in server.tail and time.monotonic() < deadline:
        time.sleep(0.05)
    assert len(group_members(server.pgid)) == 2
    started = time.monotonic()
    server.stop(grace=1)
    assert not group_members(server.pgid)
    assert time.monotonic() - started < 5


# --- the dashboard in a browser ----------------------------------------------------------


def browser_or_reason() -> str | None:
    """None when headless Chromium can be driven here, else what is missing."""
    if not os.access(CHROMIUM, os.X_OK):
        return f"{CHROMIUM} is missing (`make test` installs it as root: apt-get install chromium)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install -e '.[test]')"
    return None


@pytest.fixture
def browser_ready() -> None:
    """Under CI (CI=true) a missing browser fails the test; elsewhere it is skipped."""
    reason = browser_or_reason()
    if reason is None:
        return
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(f"the dashboard test needs a browser: {reason}")
    pytest.skip(reason)


def small_store(repo: Path) -> tuple[str, str]:
    """One run in the `main` experiment with tags, a param and train/loss over 8 steps."""
    repo.mkdir()
    (repo / "dvc.yaml").write_text("stages: {}\n")
    tracker = Tracker(root=repo)
    run_id = tracker.start(
        "main",
        "dashboard-check",
        tags={"study": "main", "model": "l2g", "variant": "browser-check", "seed": 0},
        params={"train": {"lr": 1e-4}},
    )
    for step in range(8):
        tracker.log_metrics(run_id, {"train/loss": 1.0 / (step + 1)}, step=10 * step)
    tracker.finish(run_id)
    return tracker.experiment_id("main"), run_id


class RunningUI:
    """`l2g-exp ui --port PORT` started in `repo`: `url` once it printed it, after
    `ready_s` seconds; `pgid`, the server's process group."""

    def __init__(self, repo: Path, port: int, log: Path, **env: str) -> None:
        self.port = port
        self._log = log.open("w")  # the server's output, read after a failure
        self.started = time.monotonic()
        self.proc = subprocess.Popen(
            [l2g_exp(), "ui", "--port", str(port)],
            cwd=repo,
            env=cli_env(**env),
            stdout=subprocess.PIPE,
            stderr=self._log,
            text=True,
        )
        self._lines: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()
        self.pgid: int | None = None

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._lines.put(line)

    def wait_for_url(self) -> str:
        deadline = self.started + START_TIMEOUT_S + 15
        while True:
            line = self._lines.get(timeout=max(0.1, deadline - time.monotonic()))
            if line.startswith("open http://"):
                self.ready_s = time.monotonic() - self.started
                (server,) = [pid for pid, ppid, _, _ in processes() if ppid == self.proc.pid]
                self.pgid = os.getpgid(server)
                return line.split()[1]

    def stop_and_check(self, signum: int = signal.SIGTERM) -> None:
        """`signum` to l2g-exp: it exits 0, no process of the server's group is left, and
        the port is free again."""
        assert self.pgid is not None
        members = group_members(self.pgid)
        stopped = time.monotonic()
        self.proc.send_signal(signum)
        assert self.proc.wait(timeout=30) == 0
        self.stop_s = time.monotonic() - stopped
        assert not group_members(self.pgid), group_members(self.pgid)
        assert not [pid for pid in members if pid_alive(pid)]
        check_port_free("127.0.0.1", self.port)

    def cleanup(self) -> None:
        """After a failure: whatever is left of l2g-exp and the server's group."""
        if self.proc.poll() is None:
            children = [pid for pid, ppid, _, _ in processes() if ppid == self.proc.pid]
            self.pgid = self.pgid or (os.getpgid(children[0]) if children else None)
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        if self.pgid is not None and group_members(self.pgid):
            os.killpg(self.pgid, signal.SIGKILL)
        self._log.close()


@pytest.mark.browser
def test_dashboard_in_headless_chromium(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, browser_ready: None
):
    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import expect, sync_playwright

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    repo = tmp_path / "repo"
    experiment_id, run_id = small_store(repo)
    assert (repo / "mlflow.db").exists()

    ui = RunningUI(repo, free_port(), tmp_path / "ui-stderr.log")
    try:
        url = ui.wait_for_url()
        print(f"\nl2g-exp ui printed its URL {ui.ready_s:.1f} s after it started")
        base = f"http://127.0.0.1:{ui.port}"
        assert url == f"{base}/#/experiments/{experiment_id}/runs?{WORKFLOW}"
        assert ui.pgid != os.getpgid(ui.proc.pid)  # the server runs in a group of its own
        members = group_members(ui.pgid)
        assert any("uvicorn" in args for args in members.values()), members

        with sync_playwright() as p:
            browser = p.chromium.launch_persistent_context(
                str(tmp_path / "chromium-profile"),
                executable_path=CHROMIUM,
                headless=True,
                args=CHROMIUM_FLAGS,
            )
            try:
                page = browser.new_page()
                page.set_default_timeout(20_000)
                page.goto(url)  # the address as printed: the runs table comes first
                runs = f"{base}/#/experiments/{experiment_id}/runs"
                expect(page).to_have_url(re.compile(re.escape(runs) + r"\?"))
                first_run = page.get_by_role("link", name="dashboard-check").first
                expect(first_run).to_be_visible(timeout=60_000)  # the runs table, not GenAI's
                expect(page.get_by_role("heading", name="Runs", exact=True)).to_be_visible()
                body = page.inner_text("body")
                assert "Send your first trace" not in body and "Evaluations" not in body, body
                kept = page.evaluate("Object.keys(localStorage).join(' ')")
                assert "workflowType" not in kept, kept  # the view came from the address
                # MLflow 3.18 drops the address's view on the runs table's links: the README's
                # advice, a page in GenAI's view is put right by the sidebar switch, once
                first_run.click()
                expect(page).to_have_url(re.compile(re.escape(f"{runs}/{run_id}")))
                page.get_by_role("heading", name="Tags").wait_for()
                if "Evaluations" in page.inner_text("body"):
                    page.get_by_text("Model training", exact=True).first.click()
                    expect(first_run).to_be_visible(timeout=30_000)
                    first_run.click()
                kept = page.evaluate("localStorage.getItem('mlflow.workflowType') || ''")
                expect(page).to_have_url(re.compile(re.escape(f"{runs}/{run_id}")))
                tags = page.get_by_role("heading", name="Tags").locator("xpath=..")
                expect(tags.get_by_role("status", name="variant")).to_contain_text("browser-check")
                expect(tags.get_by_role("status", name="model")).to_contain_text("l2g")
                assert "Evaluations" not in page.inner_text("body"), "GenAI pages, not runs"
                page.get_by_text("Model metrics", exact=True).first.click()
                expect(page).to_have_url(f"{runs}/{run_id}/model-metrics")
                expect(page.get_by_text("dashboard-check (train/loss)")).to_be_visible()
                chart = page.locator(".js-plotly-plot svg.main-svg, canvas").first
                expect(chart).to_be_visible()
                page.goto(f"{base}/#/experiments")  # the browser keeps the view from now on
                page.get_by_role("link", name="main", exact=True).click()
                expect(page).to_have_url(re.compile(re.escape(runs) + r"\?"))
                expect(first_run).to_be_visible(timeout=30_000)
                assert "Send your first trace" not in page.inner_text("body"), kept
                refused = []  # the ports `l2g-exp ui` refuses: Chromium refuses each of them
                for port in sorted(BROWSER_BLOCKED_PORTS):
                    try:
                        page.goto(f"http://127.0.0.1:{port}/", timeout=5_000)
                    except PlaywrightError as err:
                        if "ERR_UNSAFE_PORT" in str(err):
                            refused.append(port)
                assert refused == sorted(BROWSER_BLOCKED_PORTS)
                with pytest.raises(PlaywrightError, match="ERR_CONNECTION_REFUSED"):
                    page.goto(f"http://127.0.0.1:{free_port()}/", timeout=5_000)  # a usable one
            finally:
                browser.close()

        ui.stop_and_check()
        print(f"SIGTERM to exit: {ui.stop_s:.1f} s")
    finally:
        ui.cleanup()


def test_ui_with_mlflow_jobs_stops_the_job_runner_and_its_huey_consumers(tmp_path: Path):
    repo = tmp_path / "repo"
    repo.mkdir()
    (repo / "dvc.yaml").write_text("stages: {}\n")
    ui = RunningUI(
        repo, free_port(), tmp_path / "ui-stderr.log", MLFLOW_SERVER_ENABLE_JOB_EXECUTION="true"
    )
    try:
        ui.wait_for_url()
        print(f"\nwith MLflow's jobs, l2g-exp ui printed its URL after {ui.ready_s:.1f} s")
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            members = group_members(ui.pgid)
            if sum("huey_consumer" in args for args in members.values()) >= 2:
                break
            time.sleep(0.5)
        assert any("uvicorn" in args for args in members.values()), members
        assert sum("huey_consumer" in args for args in members.values()) >= 2, members
        ui.stop_and_check(signal.SIGINT)  # as Ctrl-C in a terminal
        print(f"SIGINT to exit: {ui.stop_s:.1f} s for {len(members)} processes")
    finally:
        ui.cleanup()
