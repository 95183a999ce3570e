"""The MLflow dashboard over the project's store (`l2g-exp ui`).

`mlflow server` is not one process: it starts uvicorn and, with MLflow's server jobs on, a
job runner with several huey_consumer children. It therefore runs in a session (and process
group) of its own, so that a Ctrl-C in the terminal reaches only `l2g-exp`, which then stops
the whole group and waits until none of its processes is left. The URL is printed only once
the server answers HTTP, and a port already taken, or one browsers refuse, is refused before
anything starts; so is a start outside a checkout when no store is named (MLflow would
create an empty mlflow.db wherever it was started).

MLflow 3's UI shows GenAI pages (traces, "Evaluations") or model-training pages (runs, model
metrics) by a workflow type it keeps in the browser (localStorage `mlflow.workflowType`,
"genai" in a browser that never chose) or reads from the address (`workflowType=` in the
query), whatever the experiment's kind tag says; the printed address therefore opens the
`main` experiment's runs with `workflowType=machine_learning`.
"""

from __future__ import annotations

import collections
import contextlib
import errno
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Sequence
from pathlib import Path

# `l2g-exp ui` prints its URL 10-16 s after it starts on the suite's busy 2-core machine
# (README, "Dashboard"); 90 s leaves room for a slower or busier one before calling it a failure.
START_TIMEOUT_S = 90.0
# MLflow's server jobs (GenAI scorers, judges, trace rollups: a job runner and eight
# huey_consumer processes) serve nothing this suite logs, and starting them more than doubles
# the time to the first answer on a busy 2-core machine (README, "Dashboard"). Off unless
# $MLFLOW_SERVER_ENABLE_JOB_EXECUTION says otherwise.
JOB_EXECUTION = "false"
# How long the server's processes get to exit after SIGTERM before the group is killed.
STOP_GRACE_S = 10.0
TAIL_LINES = 20  # the server's last output lines shown when it fails to start
# MLflow 3's UI (3.18 at least) shows an experiment's GenAI or model-training pages by its own
# sidebar switch, kept in the browser, whatever the experiment's kind tag (tracking.py) says;
# the address's `workflowType` query sets it while the address carries it.
WORKFLOW = "workflowType=machine_learning"
FIRST_EXPERIMENT = "main"  # the experiment the printed address opens (the main runs)
VIEW_HINT = (
    "the address opens the model-training pages; where a page shows GenAI's \"Send your first "
    'trace", pick "Model training" in the sidebar\'s GenAI | Model training switch (once: the '
    "browser keeps it)"
)
# The ports browsers refuse to fetch from (Chromium's restricted ports, net/base/port_util.cc,
# as Chromium 156 refuses them with ERR_UNSAFE_PORT; tests/test_dashboard.py checks each in the
# browser): a dashboard there could not be opened.
BROWSER_BLOCKED_PORTS = frozenset({
    1, 7, 9, 11, 13, 15, 17, 19, 20, 21, 22, 23, 25, 37, 42, 43, 53, 69, 77, 79, 87, 95, 101,
    102, 103, 104, 109, 110, 111, 113, 115, 117, 119, 123, 135, 137, 139, 143, 161, 179, 389,
    427, 465, 512, 513, 514, 515, 526, 530, 531, 532, 540, 548, 554, 556, 563, 587, 601, 636,
    989, 990, 993, 995, 1719, 1720, 1723, 2049, 3659, 4045, 5060, 5061, 6000, 6566, 6665, 6666,
    6667, 6668, 6669, 6697, 10080,
})  # fmt: skip
_DIRECT = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # no proxy for loopback


class DashboardError(RuntimeError):
    """Why the dashboard could not start, in words a user can act on."""


def check_browser_port(port: int, option: str = "--port") -> None:
    """DashboardError for a port browsers refuse (BROWSER_BLOCKED_PORTS), naming `option`."""
    if port in BROWSER_BLOCKED_PORTS:
        raise DashboardError(
            f"{option} {port}: browsers refuse that port (ERR_UNSAFE_PORT, a port of another "
            "protocol); choose another, e.g. 5000 or 8080"
        )


def checkout_root(start: Path | None = None) -> Path | None:
    """The checkout around `start` (default: the working folder): the nearest folder at or
    above it holding dvc.yaml or .git (DVC's experiment copies: the repository they were
    copied from); None outside any checkout."""
    from l2g.paths import repo_root

    here = Path(start or Path.cwd()).resolve()
    root = repo_root(here)
    return root if (root / "dvc.yaml").exists() or (root / ".git").exists() else None


def store_uri(store: Path | None, start: Path | None = None) -> str:
    """The SQLite store `l2g-exp ui` serves: --store FILE, else $MLFLOW_TRACKING_URI, else the
    checkout's mlflow.db. DashboardError outside a checkout with neither (MLflow would create
    an empty store in the working folder and serve it), for a named store that does not
    exist, and for a tracking server (its own dashboard)."""
    from l2g.tracking.tracker import local_store, tracking_uri

    if store is not None:
        path = Path(store).expanduser().resolve()
        if not path.is_file():
            what = "a folder" if path.is_dir() else "no such file"
            raise DashboardError(f"--store {store}: {what} (an MLflow SQLite store, mlflow.db)")
        return f"sqlite:///{path}"
    named = os.environ.get("MLFLOW_TRACKING_URI")
    if named:
        db = local_store(named)
        if db is None:
            raise DashboardError(
                f"MLFLOW_TRACKING_URI={named} is a tracking server, which is its own dashboard: "
                "open it in a browser (`l2g-exp ui` serves a SQLite store; unset the variable "
                "for the project's own)"
            )
        if not db.is_file():
            raise DashboardError(f"MLFLOW_TRACKING_URI={named}: no such file {db}")
        return named
    root = checkout_root(start)
    if root is None:
        here = Path(start or Path.cwd()).resolve()
        raise DashboardError(
            f"{here}: not in a checkout of the project (no dvc.yaml or .git here or above), so "
            "there is no store to show; run `l2g-exp ui` in the checkout, or name a store: "
            "--store PATH/mlflow.db"
        )
    return tracking_uri(root)


def first_page(url: str, uri: str) -> str:
    """The address to print: the `main` experiment's runs in the model-training view when the
    store has that experiment, else the experiments list in that view."""
    from l2g.tracking.tracker import local_store

    db = local_store(uri)
    found = None
    if db is not None and db.is_file():
        try:
            with contextlib.closing(
                sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5)
            ) as con:
                found = con.execute(
                    "SELECT experiment_id FROM experiments WHERE name = ? AND "
                    "lifecycle_stage = 'active'",
                    (FIRST_EXPERIMENT,),
                ).fetchone()
        except sqlite3.Error:
            found = None
    if found is None:
        return f"{url}/#/experiments?{WORKFLOW}"
    return f"{url}/#/experiments/{found[0]}/runs?{WORKFLOW}"


def check_port_free(host: str, port: int) -> None:
    """Bind (host, port) as the server will (SO_REUSEADDR, so a closed connection's TIME_WAIT
    does not count); raise DashboardError when the address is taken or cannot be bound."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as err:
        raise DashboardError(f"--host {host}: not an address of this machine ({err})") from None
    family, kind, proto, _, address = infos[0]
    with socket.socket(family, kind, proto) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(address)
        except OSError as err:
            if err.errno == errno.EADDRINUSE:
                raise DashboardError(
                    f"port {port} on {host} is already in use (another `l2g-exp ui`?); "
                    "stop that process or choose another with --port"
                ) from None
            raise DashboardError(f"cannot listen on {host}:{port}: {err.strerror}") from None


def browser_url(host: str, port: int) -> str:
    """The address to open: a wildcard host is reached through the loopback interface."""
    shown = {"0.0.0.0": "127.0.0.1", "": "127.0.0.1", "::": "::1"}.get(host, host)
    if ":" in shown:
        shown = f"[{shown}]"
    return f"http://{shown}:{port}"


def server_command(uri: str, host: str, port: int) -> list[str]:
    """`mlflow server` over the SQLite store `uri` (its artifacts in mlartifacts/ beside it),
    one worker."""
    from l2g.tracking.tracker import artifact_root

    artifacts = artifact_root(uri=uri)
    if artifacts is None:
        raise DashboardError(f"{uri}: not a SQLite store (`l2g-exp ui` serves mlflow.db files)")
    return [
        sys.executable,
        "-m",
        "mlflow",
        "server",
        "--backend-store-uri",
        uri,
        "--default-artifact-root",
        artifacts.as_uri(),
        "--host",
        host,
        "--port",
        str(port),
        "--workers",
        "1",
    ]


def group_pids(pgid: int) -> list[int]:
    """The processes of group `pgid` that have not exited, from /proc; without /proc, [pgid]
    while the group exists at all."""
    proc = Path("/proc")
    if not proc.is_dir():
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return []
        except PermissionError:
            pass
        return [pgid]
    pids = []
    for entry in proc.iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:  # exited meanwhile
            continue
        state, _ppid, group = stat.rsplit(")", 1)[1].split()[:3]
        if int(group) == pgid and state not in ("Z", "X"):
            pids.append(int(entry.name))
    return pids


class ServerGroup:
    """A command in a new session (its pid is the process group id of everything it
    starts), its stdout and stderr read line by line: the last TAIL_LINES kept for error
    messages and, once `forward` is set, copied to this process's stderr."""

    def __init__(self, cmd: Sequence[str], env: dict[str, str] | None = None) -> None:
        self.cmd = list(cmd)
        self.proc = subprocess.Popen(
            self.cmd,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            text=True,
            errors="replace",
        )
        self.pgid = self.proc.pid
        self.tail: collections.deque[str] = collections.deque(maxlen=TAIL_LINES)
        self.forward = threading.Event()
        self._reader = threading.Thread(target=self._read, name="server-output", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.tail.append(line.rstrip("\n"))
            if self.forward.is_set():
                try:
                    sys.stderr.write(line)
                    sys.stderr.flush()
                except (OSError, ValueError):  # stderr closed: keep draining the pipe
                    self.forward.clear()

    def last_output(self) -> str:
        return "\n".join(f"  | {line}" for line in self.tail) or "  (no output)"

    def wait_until_answers(
        self, url: str, timeout: float, stop: threading.Event | None = None
    ) -> bool:
        """Poll GET `url` until it answers 200 (True), or `stop` is set (False). Raise
        DashboardError, with the server's last output, when the command exits first or
        nothing answers within `timeout` seconds."""
        deadline = time.monotonic() + timeout
        while stop is None or not stop.is_set():
            code = self.proc.poll()
            if code is not None:
                self._reader.join(timeout=2)
                raise DashboardError(
                    f"the server exited with code {code} before answering {url}; "
                    f"its last output:\n{self.last_output()}"
                )
            try:
                with _DIRECT.open(url, timeout=2) as response:
                    if response.status == 200:
                        return True
            except (urllib.error.URLError, OSError):
                pass
            if time.monotonic() > deadline:
                raise DashboardError(
                    f"the server did not answer {url} within {timeout:.0f} s; "
                    f"its last output:\n{self.last_output()}"
                )
            time.sleep(0.2)
        return False

    def alive(self) -> bool:
        """Whether any process of the group is left (an exited one not yet reaped by its
        parent, a zombie, does not count)."""
        return bool(group_pids(self.pgid))

    def stop(self, grace: float = STOP_GRACE_S) -> None:
        """SIGTERM to the whole group, SIGKILL to whatever is left after `grace` seconds;
        returns once no process of the group is left."""
        self._signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        while self._group_left() and time.monotonic() < deadline:
            time.sleep(0.1)
        if self._group_left():
            self._signal(signal.SIGKILL)
            while self._group_left():
                time.sleep(0.05)
        self._reader.join(timeout=2)

    def _group_left(self) -> bool:
        self.proc.poll()  # reap the leader, so that a zombie does not count as alive
        return self.alive()

    def _signal(self, signum: int) -> None:
        try:
            os.killpg(self.pgid, signum)
        except ProcessLookupError:
            pass


def _say(line: str) -> None:
    print(line, flush=True)


def serve(
    host: str = "127.0.0.1",
    port: int = 5000,
    root: Path | None = None,
    timeout: float = START_TIMEOUT_S,
    echo: Callable[[str], None] = _say,
    store: Path | None = None,
) -> int:
    """Run the dashboard over `store_uri(store, root)` until SIGINT or SIGTERM (then 0) or
    until the server exits by itself (then its exit code). Raises DashboardError when it
    cannot start. Call it from the main thread: it installs the two signal handlers for its
    duration."""
    check_browser_port(port)
    uri = store_uri(store, root)
    command = server_command(uri, host, port)
    check_port_free(host, port)
    url = browser_url(host, port)
    stop = threading.Event()

    def request_stop(signum: int, frame: object) -> None:
        stop.set()

    previous = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    started = time.monotonic()
    env = dict(os.environ)
    env.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
    env.setdefault("MLFLOW_SERVER_ENABLE_JOB_EXECUTION", JOB_EXECUTION)
    server = ServerGroup(command, env=env)
    try:
        echo(f"MLflow store {uri}")
        if server.wait_until_answers(f"{url}/health", timeout, stop):
            server.forward.set()
            ready = time.monotonic() - started
            page = first_page(url, uri)
            echo(f"open {page} in a browser (ready in {ready:.1f} s; Ctrl-C stops it)")
            echo(VIEW_HINT)
        while not stop.wait(0.2):
            if server.proc.poll() is not None:
                return server.proc.returncode
        return 0
    finally:
        server.stop()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
