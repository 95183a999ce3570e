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
