"""The CLI's data commands: clear errors on bad input."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from l2g.cli import app

ROOT = Path(__file__).resolve().parents[1]


def test_render_without_objects_names_the_missing_manifest(tmp_path: Path):
    out = CliRunner().invoke(
        app,
        [
            "data",
            "render",
            "nowhere",
            "--params",
            str(ROOT / "params.yaml"),
            "--data-root",
            str(tmp_path),
        ],
    )
    assert out.exit_code == 2
    assert "nowhere/manifest.json" in out.output and "l2g-exp data objects" in out.output


def test_unknown_profile_key_is_a_usage_error(tmp_path: Path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("render:\n  viewz: 3\n")
    out = CliRunner().invoke(
        app,
        [
            "data",
            "render",
            "synthetic",
            "--params",
            str(ROOT / "params.yaml"),
            "--profile",
            str(bad),
        ],
    )
    assert out.exit_code == 2 and "render.viewz" in out.output


def test_import_refuses_a_missing_directory(tmp_path: Path):
    out = CliRunner().invoke(
        app,
        [
            "data",
            "import",
            str(tmp_path / "none"),
            "--name",
            "mine",
            "--params",
            str(ROOT / "params.yaml"),
            "--data-root",
            str(tmp_path),
        ],
    )
    assert out.exit_code == 2 and "not a directory" in out.output


def test_stats_on_an_empty_root(tmp_path: Path):
    out = CliRunner().invoke(app, ["data", "stats", "--data-root", str(tmp_path)])
    assert out.exit_code == 0 and "no data sets" in out.output


def test_repro_profiles_become_dvc_overrides_that_dvc_applies(tmp_path: Path):
    import shutil

    from dvc.utils.hydra import apply_overrides

    from l2g.params import load_config
    from l2g.repro import profile_overrides, repro_command

    params = ROOT / "params.yaml"
    assert repro_command(params, "default") == ["dvc", "repro"]
    for profile in ("smoke", "cpu-full", "paper"):
        overrides = profile_overrides(params, profile)
        cmd = repro_command(params, profile)
        assert cmd[:3] == ["dvc", "exp", "run"] and cmd[3::2] == ["-S"] * len(overrides)
        copy = tmp_path / profile / "params.yaml"
        copy.parent.mkdir()
        shutil.copy(params, copy)
        apply_overrides(copy, overrides)  # DVC's own -S parser
        assert load_config(copy) == load_config(params, profile), profile


def test_repro_dry_run_and_a_bad_profile(tmp_path: Path):
    params = ["--params", str(ROOT / "params.yaml")]
    out = CliRunner().invoke(app, ["repro", "--profile", "smoke", "--dry-run", *params])
    assert out.exit_code == 0 and out.output.startswith("dvc exp run -S ")
    assert "train.steps=12" in out.output
    bad = tmp_path / "bad.yaml"
    bad.write_text("train:\n  stepz: 3\n")
    out = CliRunner().invoke(app, ["repro", "--profile", str(bad), "--dry-run", *params])
    assert out.exit_code == 2 and "stepz" in out.output


def test_where_results_are_lists_what_a_run_wrote(tmp_path: Path):
    from l2g.repro import where_results_are

    (tmp_path / "reports" / "recordings").mkdir(parents=True)
    (tmp_path / "reports" / "recordings" / "l2g-0-synthetic.rrd").write_bytes(b"")
    lines = "\n".join(where_results_are(tmp_path))
    assert "tables.md" in lines and "1 .rrd" in lines and "l2g-exp ui" in lines
    assert "figures" not in lines  # none written
    (tmp_path / "reports" / "figures").mkdir()
    (tmp_path / "reports" / "figures" / "ablation.png").write_bytes(b"")
    assert "1 PNG" in "\n".join(where_results_are(tmp_path))


# --- the help, the flags, the profiles ------------------------------------------------------


def _commands(group, path=()):
    """(path, click command) of every command under `group`, the group itself first."""
    yield path, group
    for name, command in getattr(group, "commands", {}).items():
        yield from _commands(command, (*path, name))


def test_every_help_fits_80_columns_and_shows_each_flag_both_ways():
    import typer.main

    for path, command in _commands(typer.main.get_command(app)):
        out = CliRunner().invoke(app, [*path, "--help"], env={"COLUMNS": "80"})
        assert out.exit_code == 0, (path, out.output)
        for line in out.output.splitlines():
            assert len(line) <= 80, (path, line)
        assert "…" not in out.output and "<bool>" not in out.output, path
        for param in command.params:
            if getattr(param, "is_flag", False) and param.name != "help":
                assert param.secondary_opts, (path, param.opts)  # --x / --no-x
                assert f"{param.opts[0]} / {param.secondary_opts[0]}" in out.output, path


def test_a_flag_is_given_by_its_two_names_and_takes_no_value():
    params = ["--params", str(ROOT / "params.yaml")]
    assert CliRunner().invoke(app, ["repro", "--no-dry-run", "--dry-run", *params]).exit_code == 0
    out = CliRunner().invoke(app, ["repro", "--dry-run", "true", *params])
    assert out.exit_code == 2 and "unexpected extra argument" in out.output


def test_every_profile_is_named_where_profiles_are():
    from l2g.cli.common import PROFILES

    assert sorted(PROFILES) == sorted(p.stem for p in (ROOT / "profiles").glob("*.yaml"))
    for command in (["repro"], ["train"], ["predict"], ["bench", "infer"], ["bench", "scale"]):
        text = " ".join(CliRunner().invoke(app, [*command, "--help"]).output.split())
        assert all(name in text for name in PROFILES), (command, text)
    assert "default" in CliRunner().invoke(app, ["repro", "--help"]).output


OPTION_ERRORS = [
    (["predict", "x.npy", "--score-min", "-1"], "--score-min -1"),
    (["predict", "x.npy", "--device", "tpu"], "--device tpu"),
    (["predict", "x.npy", "--pregrasp-distance", "-0.1"], "--pregrasp-distance -0.1"),
    (["predict", "x.npy", "--rrd", "plan.txt"], "--rrd plan.txt"),
    (["train", "--seed", "-1"], "--seed"),
    (["train", "l2g", "--score-min", "0.2"], "--score-min"),
    (["bench", "infer", "--device", "gpu"], "--device gpu"),
    (["view", "x.rrd", "--web", "--port", "5061"], "--port 5061"),
    (["ui", "--port", "5061"], "--port 5061"),
    (["repro", "--dry-run", "true"], "true"),
    (["data", "render", "../x"], "../x"),
]


def test_option_errors_come_before_torch_mlflow_and_rerun_are_imported():
    """Each wrong option answered by the command's own process with none of the heavy
    packages loaded (what made them take 4-9 s), whatever the machine's speed."""
    import json
    import subprocess
    import sys

    script = (
        "import io, json, sys, contextlib\n"
        "from l2g.cli import app\n"
        "out = []\n"
        "for args in json.loads(sys.argv[1]):\n"
        "    err = io.StringIO()\n"
        "    with contextlib.redirect_stderr(err):\n"
        "        try:\n"
        "            app(args, prog_name='l2g-exp', standalone_mode=True)\n"
        "        except SystemExit as e:\n"
        "            code = e.code\n"
        "    heavy = [m for m in ('torch', 'mlflow', 'rerun', 'dvc') if m in sys.modules]\n"
        "    out.append([code, err.getvalue(), heavy])\n"
        "print(json.dumps(out))\n"
    )
    cases = [args + ["--params", str(ROOT / "params.yaml")] * (args[0] in ("train",))
             for args, _ in OPTION_ERRORS]  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", script, json.dumps(cases)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    for (args, named), (code, err, heavy) in zip(
        OPTION_ERRORS, json.loads(proc.stdout), strict=True
    ):
        assert code == 2 and err.count("\n") == 1 and err.startswith("error: "), (args, err)
        assert named in err, (args, err)
        assert heavy == [], (args, heavy)


# --- predict, validate and bench on a profile's runs ----------------------------------------


def user_checkout(tmp_path: Path) -> Path:
    """A checkout's params.yaml and profiles/ in `tmp_path` (the working folder of the
    commands below), without data."""
    import shutil

    shutil.copy(ROOT / "params.yaml", tmp_path / "params.yaml")
    shutil.copytree(ROOT / "profiles", tmp_path / "profiles")
    return tmp_path


def tiny_checkpoint(path: Path) -> Path:
    """An untrained tiny L2G saved as `l2g-exp train` saves one."""
    import dataclasses
    import json

    import torch

    from l2g.config import EncoderConfig, L2GModelConfig, ModelConfig
    from l2g.training.build import build_model
    from l2g.training.checkpoints import CHECKPOINT_FORMAT, CHECKPOINT_VERSION, save_checkpoint

    model = ModelConfig(points=256, encoder=EncoderConfig(0.125, 0.25), l2g=L2GModelConfig(16, 8))
    torch.manual_seed(0)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, {
        "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "model": "l2g",
        "model_config": json.loads(json.dumps(dataclasses.asdict(model))), "step": 0,
        "state_dict": build_model("l2g", model).state_dict(),
    })  # fmt: skip
    return path


def one_error(out) -> str:
    assert out.exit_code == 2, out.output
    lines = out.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), out.output
    return lines[0]


def test_predict_finds_a_run_in_the_profile_given_and_names_the_profile_that_has_it(
    tmp_path: Path, monkeypatch
):
    import numpy as np

    repo = user_checkout(tmp_path)
    monkeypatch.chdir(repo)
    smoke_run = tiny_checkpoint(
        repo / "data" / "profiles" / "smoke" / "runs" / "l2g-0" / "checkpoint.pt"
    )
    cloud = repo / "box.npy"
    rng = np.random.default_rng(0)
    np.save(cloud, rng.uniform([-0.03, -0.02, 0.0], [0.03, 0.02, 0.1], (2000, 3)))
    line = one_error(CliRunner().invoke(app, ["predict", str(cloud), "--device", "cpu"]))
    tried = "tried l2g-0, l2g-0/checkpoint.pt, data/runs/l2g-0/checkpoint.pt"
    assert tried in line and "profile smoke has run l2g-0: add --profile smoke" in line
    assert "dvc repro" not in line
    args = ["predict", str(cloud), "--device", "cpu", "--profile", "smoke", "--score-min", "0"]
    out = CliRunner().invoke(app, args)
    assert out.exit_code == 0, out.output
    assert f"{cloud.with_suffix('')}.grasps.json" in out.output  # the smoke run was used
    line = one_error(CliRunner().invoke(app, ["predict", str(cloud), "--model", "gpnet-1"]))
    assert line.count("data/runs/gpnet-1/checkpoint.pt") == 1
    assert "`l2g-exp repro`" in line and "`l2g-exp train gpnet --seed 1`" in line
    line = one_error(
        CliRunner().invoke(app, ["predict", str(cloud), "--model", "gpnet-1", "--profile", "smoke"])
    )
    assert "data/profiles/smoke/runs/gpnet-1/checkpoint.pt" in line
    assert "`l2g-exp repro --profile smoke`" in line and "--seed 1 --profile smoke`" in line
    assert smoke_run.is_file()


def test_validate_without_the_profile_of_its_checkpoint_names_that_profile(
    tmp_path: Path, monkeypatch
):
    repo = user_checkout(tmp_path)
    monkeypatch.chdir(repo)
    run = tiny_checkpoint(repo / "data" / "profiles" / "smoke" / "runs" / "l2g-0" / "checkpoint.pt")
    line = one_error(CliRunner().invoke(app, ["validate", str(run)]))
    assert "data/synthetic/manifest.json: profile default has no data there" in line
    assert "is a run of profile smoke: add --profile smoke" in line
    line = one_error(CliRunner().invoke(app, ["validate", str(run), "--profile", "smoke"]))
    assert "profile smoke has no data there yet" in line and "l2g-exp repro --profile smoke" in line
    line = one_error(CliRunner().invoke(app, ["bench", "step", "--profile", "smoke"]))
    assert "profile smoke has no data there yet" in line


def _plan(cloud, scores=(), best=None, camera=False):
    import numpy as np

    from l2g.evaluation.evaluate import Prediction
    from l2g.evaluation.planner import Plan

    n, z = len(scores), np.zeros
    p = Prediction(z((n, 3)), z((n, 4)), z(n) + 0.04, np.array(scores, float), z((n, 2, 3)),
                   z(n), np.asarray(cloud, np.float32), 0.01)  # fmt: skip
    return Plan(p, np.eye(4), "c.npy", camera, 0.5, best, n if best is None else 7)


def test_the_no_grasp_hint_checks_the_cloud_only_where_the_cloud_looks_off():
    import numpy as np

    from l2g.cli.tools import no_grasp_hint

    rng = np.random.default_rng(0)
    box = rng.uniform([-0.03, -0.02, 0.003], [0.03, 0.02, 0.1], (512, 3))  # on the table
    gpnet = no_grasp_hint(_plan(box), gpnet=True)
    assert "GPNet kept none" in gpnet and "0.5" in gpnet and "metres" not in gpnet
    l2g = no_grasp_hint(_plan(box), gpnet=False)
    assert "85 mm opening" in l2g and "metres" not in l2g
    floating = no_grasp_hint(_plan(box + [0, 0, 0.08]), gpnet=True)  # 8 cm above the table
    assert "floats" in floating and "metres" in floating and "--camera-frame" in floating
    speck = no_grasp_hint(_plan(box * 0.05), gpnet=False)  # 3 mm across
    assert "tiny" in speck and "metres" in speck
    lower = no_grasp_hint(_plan(box, best=0.3172), gpnet=False)
    assert "--score-min 0.31" in lower
    assert no_grasp_hint(_plan(box, scores=[0.9]), gpnet=False) is None


def test_an_import_that_keeps_no_mesh_exits_2(tmp_path: Path):
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    (meshes / "sheet.obj").write_text("v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n")  # not closed
    args = ["data", "import", str(meshes), "--name", "mine", "--params", str(ROOT / "params.yaml"),
            "--data-root", str(tmp_path / "data"), "--reports-root", str(tmp_path / "reports"),
            "--workers", "1"]  # fmt: skip
    out = CliRunner().invoke(app, args)
    assert out.exit_code == 2, out.output
    assert "0 objects in" in out.stdout and "sheet.obj: the mesh is not watertight" in out.stdout
    error = out.stderr.split("\r")[-1]  # after the progress bar
    assert error.startswith("error: ") and error.count("\n") == 1
    assert "no object imported, every mesh was skipped" in error
