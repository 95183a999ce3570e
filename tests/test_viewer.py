"""l2g.tracking.viewer and `l2g-exp view`: predict's JSON as a recording (cloud, score colours,
approach arrows), refusals as one-line errors, and the real web viewer: bound to 127.0.0.1
only, its page served, the recording streamed to the page, stopped by SIGTERM and gone with
its parent."""

from __future__ import annotations

import http.client
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import numpy as np
import pytest
from rerun.chunk import RrdReader
from typer.testing import CliRunner

from l2g.cli import app
from l2g.data.cloud_io import transform_points
from l2g.evaluation.evaluate import Prediction
from l2g.evaluation.planner import Plan, write_plan
from l2g.grasp import contacts_to_pose, quat_wxyz_to_matrix
from l2g.tracking import viewer as V
from l2g.tracking.recording import RecordingError, entity_paths, record_scalars, verify_rrd

READ_MESSAGES = "/rerun.sdk_comms.v1alpha1.MessageProxyService/ReadMessages"


def static_rows(path: Path, entity: str) -> dict:
    """{component: value} of one entity's static rows, read back from the .rrd chunks."""
    out: dict = {}
    for chunk in RrdReader(path).store().stream().to_chunks():
        if chunk.entity_path.lstrip("/") == entity:
            table = chunk.to_record_batch().to_pydict()
            out.update({k: v[-1] for k, v in table.items() if ":" in k and v[-1] is not None})
    return out


def packed(rgb: np.ndarray) -> list[int]:
    """(N, 3) uint8 -> Rerun's packed 0xRRGGBBAA colours (opaque)."""
    r, g, b = np.asarray(rgb, dtype=np.uint32).T
    return ((r << 24) | (g << 16) | (b << 8) | 0xFF).tolist()


def make_plan(tmp_path: Path, to_input: np.ndarray | None = None) -> tuple[Path, Path, Plan]:
    """A cloud file and predict's .npz and .json for three hand-made grasps on a box; the
    cloud is written in the frame `to_input` maps the table frame to (a camera's)."""
    rng = np.random.default_rng(0)
    points = rng.uniform([-0.03, -0.02, 0.0], [0.03, 0.02, 0.1], (300, 3))
    camera = to_input is not None
    to_input = np.eye(4) if to_input is None else to_input
    tmp_path.mkdir(parents=True, exist_ok=True)
    cloud = tmp_path / "box.npy"
    np.save(cloud, transform_points(to_input, points))
    z = np.array([0.03, 0.05, 0.07])
    contacts = np.stack([np.c_[np.full(3, 0.03), np.zeros(3), z],
                         np.c_[np.full(3, -0.03), np.zeros(3), z]], axis=1)  # fmt: skip
    cos = np.array([0.0, 0.5, 1.0])
    centres, quats, widths = contacts_to_pose(contacts, cos)
    scores = np.array([0.9, 0.7, 0.55])
    p = Prediction(centres, quats, widths, scores, contacts, cos, points[:64], 0.01)
    result = Plan(p, to_input, str(cloud), camera, 0.5, 0.9, 3)
    npz, js = write_plan(result, tmp_path / "box.grasps", pregrasp_distance=0.1)
    return npz, js, result


def test_score_colours():
    np.testing.assert_array_equal(V.score_colours([0.0, 0.5, 1.0]), V.SCORE_RAMP)
    np.testing.assert_array_equal(V.score_colours([-1.0, 2.0]), V.SCORE_RAMP[[0, 2]])
    mid = V.score_colours([0.75])[0]
    np.testing.assert_array_equal(mid, np.round((V.SCORE_RAMP[1] + V.SCORE_RAMP[2]) / 2))
    assert V.score_colours(np.zeros(0)).shape == (0, 3)


def test_plan_json_becomes_a_recording(tmp_path: Path):
    _, js, result = make_plan(tmp_path)
    rrd = V.record_plan_json(js, tmp_path / "view" / "plan.rrd")
    verify_rrd(rrd)
    assert {"description", "cloud", "approach", "grasps/top_010", "grasps/top_100"} <= (
        entity_paths(rrd)
    )
    cloud = static_rows(rrd, "cloud")["Points3D:positions"]
    np.testing.assert_allclose(cloud, np.load(tmp_path / "box.npy"), atol=1e-6)  # float32
    grasps = static_rows(rrd, "grasps/top_100")
    p = result.prediction
    assert len(grasps["LineStrips3D:strips"]) == 2 * 3
    assert grasps["LineStrips3D:colors"] == packed(np.repeat(V.score_colours(p.scores), 2, 0))
    assert grasps["LineStrips3D:labels"][0].startswith("#1 score 0.900 width 60 mm")
    assert len(static_rows(rrd, "grasps/top_010")["LineStrips3D:strips"]) == 2  # the best one
    arrows = static_rows(rrd, "approach")
    z_axis = quat_wxyz_to_matrix(p.quaternions_wxyz[0])[:, 2]
    np.testing.assert_allclose(arrows["Arrows3D:origins"], [p.centres[0] + 0.1 * z_axis], atol=1e-6)
    np.testing.assert_allclose(arrows["Arrows3D:vectors"], [-0.1 * z_axis], atol=1e-6)
    text = static_rows(rrd, "description")["TextDocument:text"]
    assert "box.npy" in text[0] and "approach" in text[0]


def test_camera_cloud_is_moved_into_the_table_frame(tmp_path: Path):
    c, s = np.cos(0.6), np.sin(0.6)
    to_camera = np.array([[1, 0, 0, 0.1], [0, c, -s, -0.05], [0, s, c, 0.6], [0, 0, 0, 1]])
    _, js, _ = make_plan(tmp_path, to_camera)
    rrd = V.record_plan_json(js, tmp_path / "plan.rrd")
    cloud = static_rows(rrd, "cloud")["Points3D:positions"]
    table = transform_points(np.linalg.inv(to_camera), np.load(tmp_path / "box.npy"))
    np.testing.assert_allclose(cloud, table, atol=1e-6)
    assert "camera into the table frame" in static_rows(rrd, "description")["TextDocument:text"][0]


def test_cloud_found_beside_the_json_else_from_the_npz(tmp_path: Path):
    make_plan(tmp_path / "a")
    moved = tmp_path / "b"
    (tmp_path / "a").rename(moved)  # the JSON's absolute cloud path is now stale
    js = moved / "box.grasps.json"
    rrd = V.record_plan_json(js, tmp_path / "1.rrd")
    assert len(static_rows(rrd, "cloud")["Points3D:positions"]) == 300  # the file, by its name
    (moved / "box.npy").unlink()
    rrd = V.record_plan_json(js, tmp_path / "2.rrd")
    assert len(static_rows(rrd, "cloud")["Points3D:positions"]) == 64  # what the model saw
    assert "points the model saw" in static_rows(rrd, "description")["TextDocument:text"][0]
    (moved / "box.grasps.npz").unlink()
    rrd = V.record_plan_json(js, tmp_path / "3.rrd")
    assert "cloud" not in entity_paths(rrd) and "grasps/top_100" in entity_paths(rrd)


def test_not_a_plan_is_refused(tmp_path: Path):
    cases = {
        "garbage.json": "{not json",
        "list.json": "[1, 2]",
        "nopose.json": json.dumps({"grasps": [{"score": 0.9, "width": 0.04, "table": {}}]}),
        "badpose.json": json.dumps(
            {"grasps": [{"score": 0.9, "width": 0.04, "table": {"pose": [[1, 0]]}}]}
        ),
    }
    for name, text in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(RecordingError, match=f"{name}: not the .json of `l2g-exp predict`"):
            V.record_plan_json(tmp_path / name, tmp_path / "x.rrd")
    assert not (tmp_path / "x.rrd").exists()
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(RecordingError, match="neither a Rerun recording"):
        V.recording_to_view(tmp_path / "notes.txt", tmp_path)
    with pytest.raises(RecordingError, match="no such file"):
        V.recording_to_view(tmp_path / "missing.rrd", tmp_path)


def error_line(out) -> str:
    """The one line a refused command prints (exit code 2)."""
    assert out.exit_code == 2, out.output
    lines = out.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), out.output
    return lines[0]


def view(*args: str, env: dict | None = None):
    return CliRunner().invoke(app, ["view", *args], env=env)


def test_view_refusals(tmp_path: Path):
    rrd = record_scalars(tmp_path / "train.rrd", [{"step": 0, "loss": 1.0}])
    assert "missing.rrd: no such file" in error_line(view(str(tmp_path / "missing.rrd")))
    (tmp_path / "notes.txt").write_text("x")
    assert "neither a Rerun recording" in error_line(view(str(tmp_path / "notes.txt")))
    assert "options of --web" in error_line(view(str(rrd), "--port", "9000"))
    assert "--port 70000" in error_line(view(str(rrd), "--web", "--port", "70000"))
    line = error_line(view(str(rrd), "--web", "--port", "9500", "--grpc-port", "9500"))
    assert "both 9500" in line
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        line = error_line(view(str(rrd), "--web", "--port", str(port)))
        assert f"--port {port}: the port is in use" in line
        line = error_line(view(str(rrd), "--web", "--port", "0", "--grpc-port", str(port)))
        assert f"--grpc-port {port}: the port is in use" in line


def test_a_port_browsers_refuse_is_refused(tmp_path: Path):
    rrd = record_scalars(tmp_path / "train.rrd", [{"step": 0, "loss": 1.0}])
    line = error_line(view(str(rrd), "--web", "--port", "6000"))
    assert "--port 6000: browsers refuse that port" in line
    line = error_line(view(str(rrd), "--web", "--port", "0", "--grpc-port", "5061"))
    assert "--grpc-port 5061: browsers refuse that port" in line


def test_a_recording_cut_short_is_refused_before_any_viewer_starts(tmp_path: Path):
    """A .rrd a full disk or an unfinished copy cut short: `rerun rrd verify` fails it, so
    neither viewer shows part of it without a word."""
    rrd = record_scalars(tmp_path / "train.rrd", [{"step": s, "loss": 1.0} for s in range(50)])
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(rrd.read_bytes()[: 2 * rrd.stat().st_size // 3])
    for args in (["--web", "--port", "0", "--grpc-port", "0"], []):
        started = time.monotonic()
        line = error_line(view(str(cut), *args))
        assert f"cannot view {cut}: cut.rrd is not a whole Rerun recording" in line, line
        assert "rerun rrd verify: " in line and "footer" in line, line
        assert time.monotonic() - started < 30
    header = tmp_path / "header.rrd"
    header.write_bytes(rrd.read_bytes()[:20])  # `rerun rrd verify` itself passes this one
    line = error_line(view(str(header), "--web", "--port", "0", "--grpc-port", "0"))
    assert "header.rrd is not a whole Rerun recording" in line, line


def test_view_without_a_display_suggests_web(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    _, js, _ = make_plan(tmp_path)
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "scratch"))
    (tmp_path / "scratch").mkdir()
    line = error_line(view(str(js)))
    assert f"cannot view {js}: no display available" in line
    assert f"`l2g-exp view {js} --web`" in line and "`l2g-exp view box.grasps.json` there" in line
    assert not list((tmp_path / "scratch").iterdir())  # the recording built for it is gone


# ---------------------------------------------------------------- the real web viewer


class WebView:
    """`l2g-exp view PATH --web` on free ports in a subprocess; its printed address."""

    def __init__(self, path: Path, tmp: Path) -> None:
        env = {**os.environ, "TMPDIR": str(tmp), "DVC_NO_ANALYTICS": "1"}
        self.proc = subprocess.Popen(
            [sys.executable, "-c", "from l2g.cli import app; app()", "view", str(path),
             "--web", "--port", "0", "--grpc-port", "0"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
        )  # fmt: skip
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()
        deadline = time.monotonic() + 90
        while not any(line.startswith("  http://") for line in self.lines):
            assert self.proc.poll() is None, "".join(self.lines)
            assert time.monotonic() < deadline, "no address printed: " + "".join(self.lines)
            time.sleep(0.1)
        self.url = next(line.strip() for line in self.lines if line.startswith("  http://"))
        parts = urlsplit(self.url)
        self.host, self.port = parts.hostname, parts.port
        self.source = urlsplit(parse_qs(parts.query)["url"][0])

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)

    def stop(self, sig: int = signal.SIGTERM) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(30)


def listening_addresses(port: int) -> set[str]:
    """The local addresses with a TCP socket listening on `port` (Linux /proc/net)."""
    out = set()
    for name, v6 in (("tcp", False), ("tcp6", True)):
        table = Path("/proc/net") / name
        if not table.exists():
            continue
        for row in table.read_text().splitlines()[1:]:
            local, state = row.split()[1], row.split()[3]
            address, hex_port = local.split(":")
            if state == "0A" and int(hex_port, 16) == port:
                raw = bytes.fromhex(address)
                if v6:
                    words = b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4))
                    out.add(socket.inet_ntop(socket.AF_INET6, words))
                else:
                    out.add(socket.inet_ntoa(raw[::-1]))
    return out


def other_addresses() -> set[str]:
    """This machine's IPv4 addresses other than loopback, as far as they can be found."""
    found = set()
    try:
        found |= {a[4][0] for a in socket.getaddrinfo(socket.gethostname(), None, socket.AF_INET)}
    except OSError:
        pass
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))  # no packet is sent: this only picks the route
            found.add(s.getsockname()[0])
        except OSError:
            pass
    return {a for a in found if not a.startswith("127.")}


def read_stream(host: str, port: int, origin: str, wanted: list[bytes]) -> tuple[dict, bytes]:
    """POST ReadMessages as the page does (gRPC-web, an empty request); read the streamed
    reply until every `wanted` bytes appeared or 20 s passed. (headers, body so far)."""
    conn = http.client.HTTPConnection(host, port, timeout=5)
    conn.request("POST", READ_MESSAGES, body=b"\x00\x00\x00\x00\x00", headers={
        "content-type": "application/grpc-web+proto", "x-grpc-web": "1", "origin": origin,
    })  # fmt: skip
    reply = conn.getresponse()
    body, deadline = b"", time.monotonic() + 20
    while not all(w in body for w in wanted) and time.monotonic() < deadline:
        try:
            chunk = reply.read1(65536)
        except TimeoutError:
            break
        if not chunk:
            break
        body += chunk
    headers = {k.lower(): v for k, v in reply.getheaders()}
    conn.close()
    return headers, body


def test_web_viewer_serves_a_plan_on_localhost_and_stops(tmp_path: Path):
    _, js, _ = make_plan(tmp_path / "plan")
    web = WebView(js, tmp_path)
    try:
        assert web.host == "127.0.0.1" and web.source.hostname == "127.0.0.1"
        assert web.source.scheme == "rerun+http" and web.source.path == "/proxy"
        grpc = web.source.port
        page = urllib.request.urlopen(web.url, timeout=10).read().decode()
        assert "<title>Rerun Viewer</title>" in page and "re_viewer_bg.wasm" in page
        with urllib.request.urlopen(f"http://127.0.0.1:{web.port}/re_viewer_bg.wasm") as wasm:
            assert wasm.read(4) == b"\x00asm"
        if Path("/proc/net/tcp").exists():
            assert listening_addresses(web.port) == {"127.0.0.1"}
            assert listening_addresses(grpc) == {"127.0.0.1"}
        for address in other_addresses():
            for port in (web.port, grpc):
                with pytest.raises(OSError):
                    socket.create_connection((address, port), timeout=2).close()
        origin = f"http://127.0.0.1:{web.port}"
        wanted = [b"l2g-exp", b"/grasps/top_010", b"/approach", b"/cloud"]
        headers, body = read_stream("127.0.0.1", grpc, origin, wanted)
        assert headers.get("access-control-allow-origin") == origin  # the page may read it
        assert all(w in body for w in wanted), body[:200]
        built = list(tmp_path.glob("l2g-view-*/box.grasps.rrd"))
        assert len(built) == 1  # the recording built from the JSON, while serving
    finally:
        code = web.stop(signal.SIGTERM)
    assert code == 0, "".join(web.lines)
    assert "stopped the Rerun web viewer" in "".join(web.lines)
    assert not list(tmp_path.glob("l2g-view-*"))  # the built recording is removed
    for port in (web.port, grpc):
        with pytest.raises(OSError):
            socket.create_connection(("127.0.0.1", port), timeout=2).close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_web_viewer_goes_with_its_parent(tmp_path: Path):
    rrd = record_scalars(
        tmp_path / "train.rrd", [{"step": s, "loss": 1 / (s + 1)} for s in range(5)]
    )
    web = WebView(rrd, tmp_path)
    grpc = web.source.port
    recording_id = RrdReader(rrd).recordings()[0].recording_id
    _, body = read_stream("127.0.0.1", grpc, "http://127.0.0.1", [recording_id.encode()])
    assert recording_id.encode() in body and b"/train/loss" in body
    assert web.stop(signal.SIGKILL) == -signal.SIGKILL  # no chance to stop the server itself
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", grpc), timeout=1).close()
        except OSError:
            break
        time.sleep(0.2)
    else:
        pytest.fail("the server outlived its parent")
    assert not listening_addresses(web.port) and not listening_addresses(grpc)


def test_native_viewer_that_cannot_open_a_window(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """A display that does not exist: the real viewer exits at once, and says why."""
    with socket.socket() as probe:
        if probe.connect_ex(("127.0.0.1", V.GRPC_PORT)) == 0:
            pytest.skip("a Rerun viewer already runs here; it would take the file instead")
    rrd = record_scalars(tmp_path / "train.rrd", [{"step": 0, "loss": 1.0}])
    monkeypatch.setenv("DISPLAY", ":9731")
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    line = error_line(view(str(rrd)))
    assert "the Rerun viewer exited at start" in line and "--web" in line
    assert "Error" in line  # Rerun's own reason comes along


def test_tempdir_untouched_by_a_refusal(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    (tmp_path / "bad.json").write_text("[]")
    assert "not the .json" in error_line(view(str(tmp_path / "bad.json")))
    web = view(str(tmp_path / "bad.json"), "--web", "--port", "0", "--grpc-port", "0")
    assert "not the .json" in error_line(web)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json"]
