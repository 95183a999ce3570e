"""The smoke profile's data stages through the real `dvc repro`, and the pipeline's
resume, determinism and bad-input behaviour on its outputs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from l2g.config import load_config
from l2g.dataset import DataSet, read_npz
from l2g.pipeline import data_stats, import_meshes, render_set, run_data_stage
from tests.conftest import run

SETS = ("synthetic", "external")
pytestmark = pytest.mark.slow


def test_repro_writes_every_set(smoke_repo: Path):
    cfg = load_config(smoke_repo / "params.yaml")
    for name in SETS:
        ds = DataSet(smoke_repo / "data" / name)
        objects = ds.objects()
        assert objects, name
        for obj in objects:
            for path in (ds.mesh(obj["id"]), ds.collision(obj["id"]), ds.urdf(obj["id"])):
                assert path.exists(), path
            views = read_npz(ds.views(obj["id"]), ("points", "offsets", "camera_poses", "K"))
            assert len(views["offsets"]) == cfg.render.views + 1
            assert views["points"].shape[1] == 3 and (views["points"][:, 2] > 0.002).all()
            grasps = read_npz(ds.grasps(obj["id"]), ("contacts", "outcome", "success"))
            assert grasps["contacts"].shape[1:] == (2, 3)
            assert set(np.unique(grasps["outcome"])) <= {0, 1, 2, 3, 5, 6}
            assert np.array_equal(grasps["success"], grasps["outcome"] == 0)
        for stage in ("objects", "render", "annotate"):
            report = json.loads(
                (smoke_repo / "reports" / "data" / f"{stage}-{name}.json").read_text()
            )
            assert report["set"] == name
    synthetic = DataSet(smoke_repo / "data" / "synthetic").objects()
    expected = len(cfg.objects.synthetic.categories) * 3
    assert len(synthetic) == expected
    assert {o["split"] for o in synthetic} == {"train", "val", "test"}


def test_data_report_names_profile_and_categories(smoke_repo: Path):
    text = (smoke_repo / "reports" / "data.md").read_text()
    assert "Profile `smoke`" in text
    for cat in load_config(smoke_repo / "params.yaml").objects.synthetic.categories:
        assert f"| {cat} |" in text
    stats = json.loads((smoke_repo / "reports" / "data_stats.json").read_text())
    assert set(stats["sets"]) == set(SETS)


def test_repro_again_is_up_to_date(smoke_repo: Path):
    out = run(["dvc", "status"], smoke_repo).stdout
    assert "up to date" in out, out


def test_stats_json_schema(smoke_repo: Path):
    stats = json.loads(
        run(["l2g-exp", "data", "stats", "--json", "--data-root", "data"], smoke_repo).stdout
    )
    for name in SETS:
        block = stats["sets"][name]
        assert {"objects", "views", "grasps", "positive_rate", "categories"} <= set(block)
        assert block["grasps"] > 0 and 0.0 <= block["positive_rate"] <= 1.0
        for cat in block["categories"].values():
            assert {"objects", "grasps", "positive_rate"} <= set(cat)


def test_interrupted_render_resumes_and_is_deterministic(smoke_repo: Path, tmp_path: Path):
    src = smoke_repo / "data" / "synthetic"
    dst = tmp_path / "synthetic"
    shutil.copytree(src, dst)
    ds = DataSet(dst)
    ids = [o["id"] for o in ds.objects()]
    before = read_npz(ds.views(ids[0]))
    ds.views(ids[0]).unlink()  # never written
    ds.views(ids[1]).write_bytes(b"half a file")  # a corrupt leftover
    report = render_set(
        load_config(smoke_repo / "params.yaml").render, dst, workers=1, progress=False
    )
    assert report["rendered_now"] == 2
    after = read_npz(ds.views(ids[0]))
    np.testing.assert_array_equal(before["points"], after["points"])
    np.testing.assert_array_equal(before["camera_poses"], after["camera_poses"])
    again = render_set(
        load_config(smoke_repo / "params.yaml").render, dst, workers=1, progress=False
    )
    assert again["rendered_now"] == 0


def test_annotate_is_deterministic_across_workers(smoke_repo: Path, tmp_path: Path):
    dst = tmp_path / "synthetic"
    shutil.copytree(smoke_repo / "data" / "synthetic", dst)
    shutil.rmtree(dst / "grasps")
    cfg = load_config(smoke_repo / "params.yaml")
    run_data_stage(
        "annotate", "synthetic", cfg, tmp_path, tmp_path / "reports", workers=2, progress=False
    )
    for obj in DataSet(dst).objects():
        a = read_npz(DataSet(dst).grasps(obj["id"]))
        b = read_npz(DataSet(smoke_repo / "data" / "synthetic").grasps(obj["id"]))
        for key in ("contacts", "cos", "quats_wxyz", "outcome"):
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"{obj['id']} {key}")


def test_import_user_meshes_skips_bad_files_with_reasons(smoke_repo: Path, tmp_path: Path):
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    box = trimesh.creation.box((0.05, 0.06, 0.08))
    box.export(meshes / "box.stl")
    trimesh.creation.cylinder(radius=0.03, height=0.1).export(meshes / "can.ply")
    (meshes / "empty.obj").write_text("# nothing here\n")
    bad = box.copy()
    bad.vertices[0] = [np.nan, 0.0, 0.0]
    (meshes / "nan.obj").write_text(
        "\n".join(f"v {x} {y} {z}" for x, y, z in bad.vertices)
        + "\n"
        + "\n".join(f"f {a + 1} {b + 1} {c + 1}" for a, b, c in bad.faces)
        + "\n"
    )
    cfg = load_config(smoke_repo / "params.yaml").objects.external
    report = import_meshes(meshes, tmp_path / "mine", cfg, scale=None, workers=1, progress=False)
    ds = DataSet(tmp_path / "mine")
    ids = {o["id"].rsplit("-p", 1)[0] for o in ds.objects()}
    assert ids == {"box", "can"}
    reasons = {Path(s["source"]).name: s["reason"] for s in report["skipped"]}
    assert set(reasons) == {"empty.obj", "nan.obj"}
    assert "empty.obj" in reasons["empty.obj"] and "nan.obj" in reasons["nan.obj"]
    stats = data_stats(tmp_path)
    assert stats["sets"]["mine"]["objects"] == len(ds.objects())
