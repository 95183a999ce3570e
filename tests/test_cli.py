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
