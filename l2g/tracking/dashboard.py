"""The MLflow dashboard over the project's store (`l2g-exp ui`).

`mlflow server` is not one process: it starts uvicorn and, with MLflow's server jobs on, a
job runner with several huey_consumer children. It therefore runs in a session (and process
group) of its own, so that a Ctrl-C in the terminal reaches only `l2g-exp`, which then stops
the whole group and waits until none of its processes is left. The URL is printed only once
the server answers HTTP, and a port already taken is refused before anything starts.
"""

from __future__ import annotations

import collections
import errno
import os
import signal
import socket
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
# sidebar switch, kept in the browser, whatever the experiment's kind tag (tracking.py) says.
VIEW_HINT = 'pick "Model training" in the sidebar\'s GenAI | Model training switch once'
_DIRECT = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # no proxy for loopback


class DashboardError(RuntimeError):
    """Why the dashboard could not start, in words a user can act on."""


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


def server_command(root: Path, host: str, port: int) -> list[str]:
    """`mlflow server` over the store under `root` (or the SQLite file $MLFLOW_TRACKING_URI
    names), one worker; DashboardError when $MLFLOW_TRACKING_URI is a server already."""
    from l2g.tracking.tracker import artifact_root, tracking_uri

    uri = tracking_uri(root)
    artifacts = artifact_root(root, uri)
    if artifacts is None:
        raise DashboardError(
            f"MLFLOW_TRACKING_URI={uri} is a tracking server, which is its own dashboard: open "
            "it in a browser (`l2g-exp ui` serves a SQLite store; unset the variable for the "
            "project's own)"
        )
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
) -> int:
    """Run the dashboard until SIGINT or SIGTERM (then 0) or until the server exits by
    itself (then its exit code). Raises DashboardError when it cannot start. Call it from
    the main thread: it installs the two signal handlers for its duration."""
    from l2g.tracking.tracker import repo_root, tracking_uri

    root = repo_root(root)
    command = server_command(root, host, port)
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
        echo(f"MLflow store {tracking_uri(root)}")
        if server.wait_until_answers(f"{url}/health", timeout, stop):
            server.forward.set()
            ready = time.monotonic() - started
            echo(f"open {url} in a browser (ready in {ready:.1f} s; Ctrl-C stops it)")
            echo(f"for the runs, metrics and charts, {VIEW_HINT}")
        while not stop.wait(0.2):
            if server.proc.poll() is not None:
                return server.proc.returncode
        return 0
    finally:
        server.stop()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
