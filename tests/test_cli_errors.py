"""Every CLI error a careless user can cause is one line on stderr naming the input and the
problem, exit code 2, never a traceback: bad numbers, unknown names, missing or malformed
files, directories where files are expected, and inputs the pipeline would reach too late."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from l2g.cli import app
from l2g.training.checkpoints import CHECKPOINT_FORMAT, CHECKPOINT_VERSION

ROOT = Path(__file__).resolve().parents[1]
PARAMS = str(ROOT / "params.yaml")


@pytest.fixture
def inputs(tmp_path: Path) -> Path:
    """A folder of bad inputs: malformed params files, a directory, a plain file, a file
    that is no checkpoint, a checkpoint of L2G, and a data root with an empty synthetic set
    (a manifest and nothing else)."""
    (tmp_path / "bad.yaml").write_text("model: [1, 2\n  points")
    (tmp_path / "list.yaml").write_text("- train\n- evaluate\n")
    (tmp_path / "unknown.yaml").write_text("trian:\n  steps: 3\n")
    (tmp_path / "folder").mkdir()
    (tmp_path / "note.txt").write_text("not a mesh folder\n")
    (tmp_path / "garbage.pt").write_bytes(b"not a checkpoint")
    torch.save(
        {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "model": "l2g"},
        tmp_path / "l2g.pt",
    )
    synthetic = tmp_path / "data" / "synthetic"
    synthetic.mkdir(parents=True)
    (synthetic / "manifest.json").write_text(json.dumps({"version": 1, "objects": []}))
    return tmp_path


def fails(args: list[str], *names: str, env: dict[str, str] | None = None) -> str:
    """Run the CLI; assert exit code 2, one `error: ` line on stderr naming every one of
    `names`, and no traceback; the line."""
    out = CliRunner().invoke(app, args, env=env)
    assert out.exit_code == 2, (out.exit_code, out.output, out.exception)
    assert isinstance(out.exception, SystemExit), out.exception  # no other exception
    assert "Traceback" not in out.output
    lines = out.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), out.stderr
    for name in names:
        assert name in lines[0], (name, lines[0])
    return lines[0]


# (case, arguments, what the line names); {t} is the folder of bad inputs, {p} params.yaml
CASES = [
    ("unknown command", ["trian"], ["trian"]),
    ("unknown option", ["train", "--sed", "1"], ["--sed"]),
    ("unknown model", ["train", "foo", "--params", "{p}"], ["'foo'", "l2g"]),
    ("seed not a number", ["train", "--seed", "abc"], ["--seed"]),
    ("negative seed", ["evaluate", "--seed", "-1"], ["--seed"]),
    ("params missing", ["train", "--params", "{t}/none.yaml"], ["--params", "none.yaml"]),
    ("params a directory", ["train", "--params", "{t}/folder"], ["--params", "folder"]),
    ("params not YAML", ["train", "--params", "{t}/bad.yaml"], ["bad.yaml", "YAML"]),
    ("params a list", ["train", "--params", "{t}/list.yaml"], ["list.yaml", "mapping"]),
    ("params unknown key", ["train", "--params", "{t}/unknown.yaml"], ["unknown.yaml", "trian"]),
    ("profile missing", ["train", "--params", "{p}", "--profile", "nosuch"], ["nosuch", "smoke"]),
    ("profile not YAML", ["train", "--params", "{p}", "--profile", "{t}/bad.yaml"], ["bad.yaml"]),
    (
        "data root a file",
        ["train", "--params", "{p}", "--data-root", "{t}/note.txt"],
        ["--data-root", "note.txt"],
    ),
    (
        "reports root a file",
        ["evaluate", "--params", "{p}", "--reports-root", "{t}/note.txt"],
        ["--reports-root", "note.txt"],
    ),
    (
        "train without data",
        ["train", "l2g", "--params", "{p}", "--data-root", "{t}/nowhere"],
        ["nowhere/synthetic/manifest.json"],
    ),
    (
        "train a DeCo model without pretrained weights",
        ["train", "gpnet_deco", "--params", "{p}", "--data-root", "{t}/data"],
        ["gpnet_deco", "data/pretrain/deco.pt"],
    ),
    (
        "evaluate without a checkpoint",
        ["evaluate", "l2g", "--params", "{p}", "--data-root", "{t}/data"],
        ["data/runs/l2g-0/checkpoint.pt", "l2g-exp train l2g --seed 0"],
    ),
    (
        "evaluate an unknown model",
        ["evaluate", "l2g_deco_pretrained", "--params", "{p}"],
        ["'l2g_deco_pretrained'"],
    ),
    ("evaluate with no workers", ["evaluate", "--workers", "0"], ["--workers"]),
    ("validate a missing file", ["validate", "{t}/none.pt", "--params", "{p}"], ["none.pt"]),
    ("validate a directory", ["validate", "{t}/folder", "--params", "{p}"], ["folder"]),
    ("validate a non-checkpoint", ["validate", "{t}/garbage.pt", "--params", "{p}"], ["garbage"]),
    (
        "data stage on an unknown set",
        ["data", "render", "nowhere", "--params", "{p}", "--data-root", "{t}/data"],
        ["nowhere/manifest.json"],
    ),
    (
        "objects of a set it does not build",
        ["data", "objects", "mine", "--params", "{p}", "--data-root", "{t}/data"],
        ["data import"],
    ),
    (
        "data stage with no workers",
        ["data", "render", "synthetic", "--workers", "0", "--params", "{p}"],
        ["--workers"],
    ),
    (
        "import a missing folder",
        ["data", "import", "{t}/none", "--name", "mine", "--params", "{p}"],
        ["none", "not a directory"],
    ),
    (
        "import a file",
        ["data", "import", "{t}/note.txt", "--name", "mine", "--params", "{p}"],
        ["note.txt", "not a directory"],
    ),
    (
        "import as a built-in set",
        ["data", "import", "{t}/folder", "--name", "external", "--params", "{p}"],
        ["--name external"],
    ),
    (
        "import under a path",
        ["data", "import", "{t}/folder", "--name", "../mine", "--params", "{p}"],
        ["--name", "../mine"],
    ),
    (
        "import under a relative path to a built-in set",
        ["data", "import", "{t}/folder", "--name", "./synthetic", "--params", "{p}"],
        ["--name './synthetic'", "letters, digits"],
    ),
    (
        "import under an absolute path",
        ["data", "import", "{t}/folder", "--name", "/tmp/x", "--params", "{p}"],
        ["--name '/tmp/x'"],
    ),
    (
        "import with an empty name",
        ["data", "import", "{t}/folder", "--name", "", "--params", "{p}"],
        ["--name ''"],
    ),  # fmt: skip
    (
        "import into data/'s own folder",
        ["data", "import", "{t}/folder", "--name", "runs", "--params", "{p}"],
        ["--name runs", "built-in set or folder"],
    ),
    (
        "a data stage on a set outside the data root",
        ["data", "render", "../elsewhere", "--params", "{p}", "--data-root", "{t}/data"],
        ["SET '../elsewhere'"],
    ),
    (
        "import at scale 0",
        ["data", "import", "{t}/folder", "--name", "m", "--scale", "0", "--params", "{p}"],
        ["--scale"],
    ),
    (
        "import at a scale that is no number",
        ["data", "import", "{t}/folder", "--name", "m", "--scale", "mm"],
        ["--scale"],
    ),
    ("import without a name", ["data", "import", "{t}/folder"], ["--name"]),
    ("stats of a missing root", ["data", "stats", "--data-root", "{t}/nowhere"], ["nowhere"]),
    ("stats of a file", ["data", "stats", "--data-root", "{t}/note.txt"], ["note.txt"]),
    ("bench sim with no workers", ["bench", "sim", "--workers", "0"], ["--workers"]),
    ("bench sim with no candidates", ["bench", "sim", "--candidates", "0"], ["--candidates"]),
    ("bench sim with no sample", ["bench", "sim", "--sample", "-3"], ["--sample"]),
    ("bench render with no views", ["bench", "render", "--views", "0"], ["--views"]),
    ("bench render with no width", ["bench", "render", "--width", "0"], ["--width"]),
    (
        "bench infer: a missing checkpoint",
        ["bench", "infer", "--model", "l2g=/nonexistent.pt", "--params", "{p}"],
        ["--model l2g=/nonexistent.pt", "no such file"],
    ),
    (
        "bench infer: an unknown model",
        ["bench", "infer", "--model", "foo=x.pt", "--params", "{p}"],
        ["'foo'", "gpnet"],
    ),
    (
        "bench infer: a model without its checkpoint",
        ["bench", "infer", "--model", "gpnet=", "--params", "{p}"],
        ["--model gpnet="],
    ),
    (
        "bench infer: a directory",
        ["bench", "infer", "--model", "l2g={t}/folder", "--params", "{p}"],
        ["folder", "directory"],
    ),
    (
        "bench infer: a non-checkpoint",
        ["bench", "infer", "--model", "l2g={t}/garbage.pt", "--params", "{p}"],
        ["garbage.pt", "not a torch checkpoint that loads safely"],
    ),
    (
        "bench infer: another model's checkpoint",
        ["bench", "infer", "--model", "gpnet={t}/l2g.pt", "--params", "{p}"],
        ["l2g.pt", "'l2g', not 'gpnet'"],
    ),
    ("bench infer: no views", ["bench", "infer", "--views", "0"], ["--views"]),
    (
        "bench infer: a device that is none",
        ["bench", "infer", "--device", "gpu", "--params", "{p}"],
        ["--device gpu"],
    ),
    (
        "bench infer: a negative proposal cap",
        ["bench", "infer", "--fresh-proposal-cap", "-1"],
        ["--fresh-proposal-cap"],
    ),
]


@pytest.mark.parametrize("case, args, names", CASES, ids=[c[0] for c in CASES])
def test_a_bad_input_is_one_line_naming_it(inputs: Path, case: str, args, names):
    def fill(text: str) -> str:
        return text.format(t=inputs, p=PARAMS)

    fails([fill(a) for a in args], *(fill(n) for n in names))


def test_train_without_data_leaves_no_run_folder(inputs: Path):
    fails(["train", "l2g", "--params", PARAMS, "--data-root", str(inputs / "nowhere")])
    assert not (inputs / "nowhere").exists()


def test_evaluate_checks_every_test_set_before_evaluating(inputs: Path):
    run = inputs / "data" / "runs" / "l2g-0"
    run.mkdir(parents=True)
    (run / "checkpoint.pt").write_bytes(b"")
    args = ["evaluate", "l2g", "--params", PARAMS, "--data-root", str(inputs / "data")]
    fails(args, "data/external/manifest.json")


def test_a_bad_worker_count_in_the_environment(inputs: Path):
    fails(["data", "render", "synthetic", "--params", PARAMS], "L2G_WORKERS", env={
        "L2G_WORKERS": "two"})  # fmt: skip


def test_report_without_metrics(inputs: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.chdir(inputs)  # the profile's reports/ is relative to the working folder
    fails(["report", "--params", PARAMS], "reports/metrics", "l2g-exp evaluate")


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA device is present")
def test_bench_infer_on_cuda_without_a_gpu():
    fails(["bench", "infer", "--device", "cuda", "--params", PARAMS], "--device cuda", "CUDA")


@pytest.mark.parametrize(
    "args, name",
    [
        (["train", "foo"], "'foo'"),
        (["evaluate", "l2g", "--data-root", "{t}/data"], "checkpoint.pt"),
        (["bench", "infer", "--model", "l2g=/nonexistent.pt"], "/nonexistent.pt"),
        (["train", "--seed", "x"], "--seed"),
    ],
)
def test_the_installed_command_prints_one_line(inputs: Path, args: list[str], name: str):
    """The console script `l2g-exp`, as a user runs it (typer's own error display and
    traceback printing are in this path, not in CliRunner's)."""
    exe = Path(sys.executable).parent / "l2g-exp"
    cmd = [str(exe), *(a.format(t=inputs) for a in args), "--params", PARAMS]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=inputs, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and name in lines[0], proc.stderr
