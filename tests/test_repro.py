"""`l2g-exp repro --profile`: a profile's experiment swaps in its own dvc.lock and metrics file
and puts the workspace's params.yaml, dvc.lock and metrics file back, whatever happens; DVC's
warnings about outputs not in the lock yet become one line; profiles have folders of their
own."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from l2g.config import ConfigError
from l2g.params import load_config
from l2g.repro import DvcWarnings, profile_workspace, results_folder

ROOT = Path(__file__).resolve().parents[1]


def workspace(tmp_path: Path) -> Path:
    shutil.copy(ROOT / "params.yaml", tmp_path / "params.yaml")
    shutil.copytree(ROOT / "profiles", tmp_path / "profiles")
    (tmp_path / "dvc.lock").write_text("schema: '2.0'\nstages: {default: {}}\n")
    return tmp_path / "params.yaml"


def test_every_profile_has_folders_of_its_own() -> None:
    default = load_config(ROOT / "params.yaml").paths
    assert (default.data, default.reports) == ("data", "reports")
    for name in ("smoke", "cpu-full", "paper"):
        paths = load_config(ROOT / "params.yaml", name).paths
        assert paths.data == f"data/profiles/{name}" and paths.reports == f"reports/profiles/{name}"


def test_a_profile_sharing_the_defaults_folders_is_refused(tmp_path: Path) -> None:
    mine = tmp_path / "mine.yaml"
    mine.write_text("profile: mine\ntrain:\n  steps: 400\n")
    with pytest.raises(ConfigError, match="paths.data: data/profiles/mine"):
        load_config(ROOT / "params.yaml", mine)
    mine.write_text("profile: mine\npaths:\n  data: ../elsewhere\n  reports: reports/mine\n")
    with pytest.raises(ConfigError, match="inside the repository"):
        load_config(ROOT / "params.yaml", mine)


def test_the_workspace_is_put_back_and_the_profiles_lock_kept(tmp_path: Path) -> None:
    params = workspace(tmp_path)
    original = {p: p.read_bytes() for p in (params, tmp_path / "dvc.lock")}
    with profile_workspace(params, "smoke") as results:
        assert results == tmp_path / "reports" / "profiles" / "smoke"
        assert not (tmp_path / "dvc.lock").exists()  # the first run starts without a lock
        params.write_text(params.read_text() + "# the experiment's params\n")
        (tmp_path / "dvc.lock").write_text("schema: '2.0'\nstages: {smoke: {}}\n")
    assert {p: p.read_bytes() for p in original} == original
    assert "smoke: {}" in (results / "dvc.lock").read_text()
    assert (results / "params.yaml").read_text().endswith("# the experiment's params\n")
    with profile_workspace(params, "smoke"):  # the next run starts from the kept lock
        assert "smoke: {}" in (tmp_path / "dvc.lock").read_text()
    assert {p: p.read_bytes() for p in original} == original


def test_the_shared_metrics_file_is_the_profiles_during_its_run_only(tmp_path: Path) -> None:
    """reports/headline.json, DVC's metrics for every profile: the default's outside a
    profile's run; inside it, the profile's own copy once it has one (what its kept lock
    recorded), so DVC finds its report stage unchanged."""
    params = workspace(tmp_path)
    metrics = tmp_path / "reports" / "headline.json"
    metrics.parent.mkdir()
    metrics.write_text('{"l2g": 79.9}')
    with profile_workspace(params, "smoke") as results:
        assert metrics.read_text() == '{"l2g": 79.9}'  # a first run: the stage will write it
        metrics.write_text('{"l2g": 0.0}')  # the report stage, in the experiment
        (results / "headline.json").parent.mkdir(parents=True)
        (results / "headline.json").write_text('{"l2g": 0.0}')
        (tmp_path / "dvc.lock").write_text("schema: '2.0'\nstages: {smoke: {}}\n")
    assert metrics.read_text() == '{"l2g": 79.9}'
    with profile_workspace(params, "smoke"):
        assert metrics.read_text() == '{"l2g": 0.0}'
    assert metrics.read_text() == '{"l2g": 79.9}'


def test_dvcs_warnings_of_outputs_not_in_the_lock_become_one_line() -> None:
    out: list[bytes] = []
    warnings = DvcWarnings("smoke", out.append)
    lines = b"".join(
        f"WARNING: No file hash info found for '/r/data/profiles/smoke/{name}'. It won't be "
        "created.\n".encode()
        for name in ("runs/l2g-0", "synthetic/views", "eval/l2g-0")
    )
    stream = lines + b"Running stage 'objects@synthetic':\n> python stages/objects.py\n"
    stream += b"\rtrain l2g:  17%|##  | 1/6\rtrain l2g: 100%|####| 6/6\n"
    stream += b"WARNING: something else DVC says\n"
    for i in range(0, len(stream), 7):  # as a pipe delivers it, in pieces
        warnings.feed(stream[i : i + 7])
    warnings.close()
    text = b"".join(out).decode()
    assert warnings.count == 3 and "No file hash info found for '" not in text
    assert text.startswith("DVC: 3 outputs of profile smoke have no entry in its lock yet")
    assert text.count("\n") == 5  # the summary, then every other line as it came
    assert text.endswith(
        "Running stage 'objects@synthetic':\n> python stages/objects.py\n"
        "\rtrain l2g:  17%|##  | 1/6\rtrain l2g: 100%|####| 6/6\n"
        "WARNING: something else DVC says\n"
    )


def test_the_workspace_is_put_back_after_an_error(tmp_path: Path) -> None:
    params = workspace(tmp_path)
    original = {p: p.read_bytes() for p in (params, tmp_path / "dvc.lock")}
    with pytest.raises(KeyboardInterrupt), profile_workspace(params, "smoke"):
        (tmp_path / "dvc.lock").write_text("half-written")
        raise KeyboardInterrupt
    assert {p: p.read_bytes() for p in original} == original
    assert (results_folder(params, "smoke") / "dvc.lock").read_text() == "half-written"


def test_one_profile_run_at_a_time(tmp_path: Path) -> None:
    params = workspace(tmp_path)
    with profile_workspace(params, "smoke"):
        with pytest.raises(ConfigError, match="another"), profile_workspace(params, "cpu-full"):
            pass


def test_a_profile_extends_another_key_by_key(tmp_path: Path) -> None:
    params = workspace(tmp_path)
    (tmp_path / "profiles" / "mine.yaml").write_text(
        "extends: smoke\nprofile: mine\npaths: {data: data/profiles/mine, reports: "
        "reports/profiles/mine}\ntrain: {steps: 20}\n"
    )
    mine, smoke = load_config(params, "mine"), load_config(params, "smoke")
    assert mine.train.steps == 20 and mine.train.batch_size == smoke.train.batch_size
    assert mine.model == smoke.model and mine.profile == "mine"
    released, paper = load_config(params, "released"), load_config(params, "paper")
    assert released.model == paper.model and released.train == paper.train
    assert released.data.generate == () and set(released.data.released) == {"synthetic", "external"}
    (tmp_path / "profiles" / "a.yaml").write_text("extends: b\n")
    (tmp_path / "profiles" / "b.yaml").write_text("extends: a\n")
    with pytest.raises(ConfigError, match="circle"):
        load_config(params, "a")


def test_a_released_set_is_given_to_dvc_as_a_new_mapping(tmp_path: Path) -> None:
    """params.yaml's data.released is empty: `dvc exp run -S` must add its names (++)."""
    from l2g.repro import profile_overrides

    overrides = profile_overrides(workspace(tmp_path), "released")
    assert "data.generate=[]" in overrides
    assert (
        '++data.released={synthetic:{path:"released/ShapeNetSem-8",resolution:224,'
        'val_share:0.1,test_only:false},external:{path:"released/YCB-76",resolution:224,'
        "val_share:0.0,test_only:true,crop:false}}"
    ) in overrides


def test_a_missing_released_folder_is_named_before_dvc_runs(tmp_path: Path) -> None:
    from l2g.repro import repro_command

    params = workspace(tmp_path)
    with pytest.raises(ConfigError, match=r"released/ShapeNetSem-8: no folder there for "
                       r"data.released.synthetic.path of profile released"):  # fmt: skip
        repro_command(params, "released")
    (tmp_path / "released" / "ShapeNetSem-8").mkdir(parents=True)
    (tmp_path / "released" / "YCB-76").mkdir()
    assert repro_command(params, "released")[:3] == ["dvc", "exp", "run"]


@pytest.mark.parametrize(
    "data, message",
    [
        ({"generate": ["synthetic", "shapenet"]}, "unknown set 'shapenet'"),
        ({"generate": ["synthetic"]}, r"\['external'\] neither made"),
        ({"released": {"synthetic": {"path": "x"}}}, "each set is made once"),
        (
            {"generate": ["synthetic"], "released": {"external": {"path": ""}}},
            "data.released.external.path: the folder",
        ),
        (
            {"generate": ["synthetic"], "released": {"external": {"path": "x", "val_share": 0.9}}},
            r"val_share must be in \[0, 0.5\]",
        ),
    ],  # fmt: skip
)
def test_each_set_is_made_or_imported_exactly_once(tmp_path: Path, data, message) -> None:
    import yaml

    params = workspace(tmp_path)
    mine = tmp_path / "mine.yaml"
    paths = {"data": "data/profiles/mine", "reports": "reports/profiles/mine"}
    mine.write_text(yaml.safe_dump({"profile": "mine", "paths": paths, "data": data}))
    with pytest.raises(ConfigError, match=message):
        load_config(params, mine)


# A stand-in for `dvc exp run`: what DVC does to the workspace before a stage ends (the
# experiment's params.yaml and dvc.lock written, its files staged, HEAD detached), then a
# stage that runs until it is stopped. IGNORE: it ignores SIGINT (a DVC that will not end).
FAKE_DVC = """\
import pathlib, signal, subprocess, sys, time
root = pathlib.Path.cwd()
if "IGNORE" in sys.argv[0]:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
(root / "params.yaml").write_text((root / "params.yaml").read_text() + "# the experiment\\n")
(root / "dvc.lock").write_text("schema: '2.0'\\nstages: {experiment: {}}\\n")
for i in range(46):
    (root / f"out{i}.txt").write_text(str(i))
subprocess.run(["git", "add", "-A"], check=True)
subprocess.run(["git", "checkout", "-q", "--detach"], check=True)
stage = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
(root / "stage.pid").write_text(str(stage.pid))
stage.wait()
time.sleep(120)
"""


def _git_repo(tmp_path: Path) -> Path:
    import subprocess

    repo = tmp_path / "repo"
    repo.mkdir()
    workspace(repo)
    (repo / "dvc.yaml").write_text("stages: {}\n")
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run(["git", "init", "-q", "-b", "main"], cwd=repo, check=True)
    subprocess.run([*git, "add", "-A"], cwd=repo, check=True)
    subprocess.run([*git, "commit", "-qm", "start"], cwd=repo, check=True)
    return repo


@pytest.mark.parametrize(
    ("signum", "fake"),
    [("SIGTERM", "dvc"), ("SIGINT", "dvc"), ("SIGTERM", "dvc-IGNORE")],
)
def test_a_profile_run_stopped_mid_stage_puts_the_workspace_back(tmp_path: Path, signum, fake):
    """SIGTERM or SIGINT to `l2g-exp repro --profile smoke` while a stage runs: params.yaml,
    dvc.lock, git's index and HEAD as before, the stage ended, one line saying so; a DVC
    that ignores the signal is killed after the grace period."""
    import signal
    import subprocess
    import sys
    import time

    repo = _git_repo(tmp_path)
    before = {p: (repo / p).read_bytes() for p in ("params.yaml", "dvc.lock")}
    index = (repo / ".git" / "index").read_bytes()
    (tmp_path / fake).write_text(f"#!{sys.executable}\n" + FAKE_DVC)
    (tmp_path / fake).chmod(0o755)
    driver = (
        "import sys; from pathlib import Path; import l2g.repro as R\n"
        f"R.dvc_executable = lambda: {str(tmp_path / fake)!r}; R.STOP_GRACE = 2\n"
        "R.repro_command = lambda params, profile: ['dvc', 'exp', 'run']\n"
        "sys.exit(R.run_profile(Path('params.yaml'), 'smoke')[0])\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", driver], cwd=repo, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip
    deadline = time.monotonic() + 60
    while not (repo / "stage.pid").exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert (repo / "stage.pid").exists(), proc.stderr.read() if proc.poll() is not None else ""
    time.sleep(0.3)
    proc.send_signal(getattr(signal, signum))
    code = proc.wait(timeout=30)
    stage = int((repo / "stage.pid").read_text())
    assert code == 128 + getattr(signal, signum)
    lines = proc.stderr.read().strip().splitlines()
    assert lines[-1] == (f"error: repro --profile smoke stopped by {signum}: params.yaml, "
                         "dvc.lock and git's index put back as they were")  # fmt: skip
    assert {p: (repo / p).read_bytes() for p in before} == before
    assert (repo / ".git" / "index").read_bytes() == index
    status = subprocess.run(["git", "status", "--porcelain"], cwd=repo, capture_output=True,
                            text=True, check=True).stdout  # fmt: skip
    assert not [line for line in status.splitlines() if not line.startswith("??")], status
    head = subprocess.run(["git", "symbolic-ref", "HEAD"], cwd=repo, capture_output=True,
                          text=True).stdout.strip()  # fmt: skip
    assert head == "refs/heads/main"
    time.sleep(0.2)
    assert not Path(f"/proc/{stage}").exists() or "Z" in Path(f"/proc/{stage}/stat").read_text()
    kept = repo / "reports" / "profiles" / "smoke"
    assert "experiment" in (kept / "dvc.lock").read_text()  # the experiment's lock, kept


def test_real_dvc_stopped_by_sigterm_mid_stage_leaves_the_workspace_as_it_was(tmp_path: Path):
    """The same with DVC itself: `dvc exp run -S` of the smoke profile's keys on a one-stage
    pipeline whose stage waits; SIGTERM to the driver once the stage runs."""
    import signal
    import subprocess
    import sys
    import time

    repo = _git_repo(tmp_path)
    (repo / "dvc.yaml").write_text(
        'stages:\n  wait:\n    cmd: python -c "import pathlib, time; '
        "pathlib.Path('started').write_text('1'); time.sleep(60)\"\n"
        "    params: [train.steps]\n    outs: [out.txt]\n"
    )
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run([sys.executable, "-m", "dvc", "init", "-q"], cwd=repo, check=True)
    (repo / ".gitignore").write_text("/started\n")
    subprocess.run([*git, "add", "-A"], cwd=repo, check=True)
    subprocess.run([*git, "commit", "-qm", "dvc"], cwd=repo, check=True)
    before = {p: (repo / p).read_bytes() for p in ("params.yaml", "dvc.lock")}
    driver = ("import sys; from pathlib import Path; import l2g.repro as R\n"
              "sys.exit(R.run_profile(Path('params.yaml'), 'smoke')[0])\n")  # fmt: skip
    proc = subprocess.Popen([sys.executable, "-c", driver], cwd=repo, stderr=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, text=True)  # fmt: skip
    deadline = time.monotonic() + 120
    while not (repo / "started").exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert (repo / "started").exists(), proc.stderr.read()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=90) == 128 + signal.SIGTERM
    assert proc.stderr.read().strip().endswith("git's index put back as they were")
    assert {p: (repo / p).read_bytes() for p in before} == before
    status = subprocess.run(["git", "status", "--porcelain"], cwd=repo, capture_output=True,
                            text=True, check=True).stdout  # fmt: skip
    assert status == "", status
    head = subprocess.run(["git", "symbolic-ref", "HEAD"], cwd=repo, capture_output=True,
                          text=True).stdout.strip()  # fmt: skip
    assert head == "refs/heads/main"


def test_a_bad_dash_s_value_is_one_line_and_dvcs_params_are_put_back(tmp_path: Path):
    """`dvc exp run -S train.lr=nan`: DVC writes the value into params.yaml and runs the first
    stage, whose config check refuses it: one line (no traceback in DVC's log), params.yaml
    as committed, the experiment's kept in .dvc/tmp/failed-params.yaml."""
    import subprocess
    import sys

    repo = _git_repo(tmp_path)
    (repo / "dvc.yaml").write_text(
        'stages:\n  check:\n    cmd: python -c "from l2g.params import one_line_errors, '
        'stage_config; one_line_errors(stage_config)()"\n    params: [train.lr]\n'
    )
    (repo / "dvc.lock").unlink()  # none yet: the stand-in lock is not one DVC reads
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run([sys.executable, "-m", "dvc", "init", "-q"], cwd=repo, check=True)
    subprocess.run([*git, "add", "-A"], cwd=repo, check=True)
    subprocess.run([*git, "commit", "-qm", "dvc"], cwd=repo, check=True)
    committed = (repo / "params.yaml").read_bytes()
    done = subprocess.run([sys.executable, "-m", "dvc", "exp", "run", "-S", "train.lr=nan"],
                          cwd=repo, capture_output=True, text=True, timeout=120)  # fmt: skip
    out = done.stdout + done.stderr
    assert done.returncode != 0 and "Traceback" not in out, out
    (line,) = [x for x in out.splitlines() if x.startswith("error: ")]
    assert line.startswith("error: params.yaml: 'train.lr' must be a finite number, got nan; "
                           "params.yaml put back as at ")  # fmt: skip
    assert (repo / "params.yaml").read_bytes() == committed
    assert "lr: .nan" in (repo / ".dvc" / "tmp" / "failed-params.yaml").read_text()


def test_outside_an_experiment_a_bad_value_is_one_line_and_nothing_is_touched(
    tmp_path: Path, monkeypatch, capsys
):
    from l2g.params import one_line_errors, stage_config

    workspace(tmp_path)
    text = (tmp_path / "params.yaml").read_text().replace("  lr: 1.0e-3 ", "  lr: .nan ", 1)
    (tmp_path / "params.yaml").write_text(text)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DVC_EXP_BASELINE_REV", raising=False)
    with pytest.raises(SystemExit) as stop:
        one_line_errors(stage_config)()
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err == "error: params.yaml: 'train.lr' must be a finite number, got nan\n"
    assert (tmp_path / "params.yaml").read_text() == text
