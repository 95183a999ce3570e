"""The smoke profile's data stages through the real `dvc repro`, and the pipeline's
resume, determinism and bad-input behaviour on its outputs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from l2g.data.dataset import DataSet, read_npz
from l2g.params import load_config
from l2g.pipeline.data import data_stats, render_set, run_data_stage
from l2g.pipeline.objects import import_meshes
from tests.conftest import SMOKE_DATA, SMOKE_PARAMS, SMOKE_REPORTS, SmokeRun, run

SETS = ("synthetic", "external")
pytestmark = pytest.mark.slow


def test_repro_writes_every_set(smoke_repo: Path):
    cfg = load_config(smoke_repo / SMOKE_PARAMS)
    for name in SETS:
        ds = DataSet(smoke_repo / SMOKE_DATA / name)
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
                (smoke_repo / SMOKE_REPORTS / "data" / f"{stage}-{name}.json").read_text()
            )
            assert report["set"] == name
    synthetic = DataSet(smoke_repo / SMOKE_DATA / "synthetic").objects()
    expected = len(cfg.objects.synthetic.categories) * 3
    assert len(synthetic) == expected
    assert {o["split"] for o in synthetic} == {"train", "val", "test"}


def test_data_report_names_profile_and_categories(smoke_repo: Path):
    text = (smoke_repo / SMOKE_REPORTS / "data.md").read_text()
    assert "Profile `smoke`" in text
    for cat in load_config(smoke_repo / SMOKE_PARAMS).objects.synthetic.categories:
        assert f"| {cat} |" in text
    stats = json.loads((smoke_repo / SMOKE_REPORTS / "data_stats.json").read_text())
    assert set(stats["sets"]) == set(SETS)


def test_smoke_repro_in_a_clone_leaves_the_default_untouched(smoke_run: SmokeRun):
    """A user's clone: `l2g-exp repro --profile smoke` writes only its own folders (git sees
    just reports/profiles/, as the README says), the committed results are as they were."""
    repo = smoke_run.repo
    assert smoke_run.status.splitlines() == ["?? reports/profiles/"], smoke_run.status
    assert run(["git", "diff", "--stat", "HEAD"], repo).stdout == ""
    assert (repo / SMOKE_REPORTS / "dvc.lock").is_file()
    assert "train.steps=12" not in (repo / "params.yaml").read_text()
    assert str(repo / SMOKE_REPORTS / "tables.md") in smoke_run.output
    head = json.loads((repo / SMOKE_REPORTS / "headline.json").read_text())
    assert set(head) == {"l2g", "gpnet", "l2g_deco", "gpnet_deco"}  # DVC's metrics, small
    shown = run(["dvc", "metrics", "show", "--json"], repo).stdout
    assert len(shown) < 20_000


def test_repro_again_is_up_to_date(smoke_repo: Path):
    """The profile's kept dvc.lock: a second run finds every stage done and runs none."""
    out = run(["l2g-exp", "repro", "--profile", "smoke"], smoke_repo).stdout
    assert "Running stage" not in out, out
    assert run(["git", "status", "--porcelain"], smoke_repo).stdout == "?? reports/profiles/\n"


def test_stats_json_schema(smoke_repo: Path):
    stats = json.loads(
        run(
            ["l2g-exp", "data", "stats", "--json", "--data-root", str(SMOKE_DATA)], smoke_repo
        ).stdout
    )
    for name in SETS:
        block = stats["sets"][name]
        assert {"objects", "views", "grasps", "positive_rate", "categories"} <= set(block)
        assert block["grasps"] > 0 and 0.0 <= block["positive_rate"] <= 1.0
        for cat in block["categories"].values():
            assert {"objects", "grasps", "positive_rate"} <= set(cat)


def test_interrupted_render_resumes_and_is_deterministic(smoke_repo: Path, tmp_path: Path):
    src = smoke_repo / SMOKE_DATA / "synthetic"
    dst = tmp_path / "synthetic"
    shutil.copytree(src, dst)
    ds = DataSet(dst)
    ids = [o["id"] for o in ds.objects()]
    before = read_npz(ds.views(ids[0]))
    before_bytes = ds.views(ids[0]).read_bytes()
    ds.views(ids[0]).unlink()  # never written
    ds.views(ids[1]).write_bytes(b"half a file")  # a corrupt leftover
    report = render_set(
        load_config(smoke_repo / SMOKE_PARAMS).render, dst, workers=1, progress=False
    )
    assert report["rendered_now"] == 2
    after = read_npz(ds.views(ids[0]))
    np.testing.assert_array_equal(before["points"], after["points"])
    np.testing.assert_array_equal(before["camera_poses"], after["camera_poses"])
    assert ds.views(ids[0]).read_bytes() == before_bytes  # no time inside: the same file
    again = render_set(
        load_config(smoke_repo / SMOKE_PARAMS).render, dst, workers=1, progress=False
    )
    assert again["rendered_now"] == 0


def test_annotate_is_deterministic_across_workers(smoke_repo: Path, tmp_path: Path):
    dst = tmp_path / "synthetic"
    shutil.copytree(smoke_repo / SMOKE_DATA / "synthetic", dst)
    shutil.rmtree(dst / "grasps")
    cfg = load_config(smoke_repo / SMOKE_PARAMS)
    run_data_stage(
        "annotate", "synthetic", cfg, tmp_path, tmp_path / "reports", workers=2, progress=False
    )
    for obj in DataSet(dst).objects():
        a = read_npz(DataSet(dst).grasps(obj["id"]))
        b = read_npz(DataSet(smoke_repo / SMOKE_DATA / "synthetic").grasps(obj["id"]))
        for key in ("contacts", "cos", "quats_wxyz", "outcome"):
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"{obj['id']} {key}")
        same = DataSet(dst).grasps(obj["id"]).read_bytes() == (
            DataSet(smoke_repo / SMOKE_DATA / "synthetic").grasps(obj["id"]).read_bytes()
        )
        assert same, f"{obj['id']}: the same grasps, other bytes"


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
    cfg = load_config(smoke_repo / SMOKE_PARAMS).objects.external
    report = import_meshes(meshes, tmp_path / "mine", cfg, scale=None, workers=1, progress=False)
    ds = DataSet(tmp_path / "mine")
    ids = {o["id"].rsplit("-p", 1)[0] for o in ds.objects()}
    assert ids == {"box", "can"}
    reasons = {Path(s["source"]).name: s["reason"] for s in report["skipped"]}
    assert set(reasons) == {"empty.obj", "nan.obj"}
    assert "empty.obj" in reasons["empty.obj"] and "nan.obj" in reasons["nan.obj"]
    stats = data_stats(tmp_path)
    assert stats["sets"]["mine"]["objects"] == len(ds.objects())


def test_import_fixes_inward_faces_skips_what_the_gripper_cannot_hold_and_sees_new_content(
    smoke_repo: Path, tmp_path: Path
):
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    inward = trimesh.creation.box((0.05, 0.06, 0.08))
    inward.invert()  # normals pointing in: Qhull failed on its decomposition, aborting import
    inward.export(meshes / "inward.obj")
    trimesh.creation.box((0.3, 0.3, 0.3)).export(meshes / "crate.obj")  # wider than 85 mm
    trimesh.creation.box((0.001,) * 3).export(meshes / "speck.obj")  # 1 mm: nothing to reach
    cfg = load_config(smoke_repo / SMOKE_PARAMS).objects.external
    report = import_meshes(meshes, tmp_path / "mine", cfg, scale=None, workers=1, progress=False)
    ds = DataSet(tmp_path / "mine")
    kept = {o["id"].rsplit("-p", 1)[0] for o in ds.objects()}
    assert kept == {"inward"} and all(o["graspable"] for o in ds.objects())
    reasons = {Path(s["source"]).name for s in report["skipped"]}
    assert reasons == {"crate.obj", "speck.obj"}
    assert all("gripper" in s["reason"] for s in report["skipped"])
    before = trimesh.load(ds.mesh("inward-p0")).extents.max()
    trimesh.creation.box((0.05, 0.06, 0.07)).export(meshes / "inward.obj")  # same name, new mesh
    import_meshes(meshes, tmp_path / "mine", cfg, scale=None, workers=1, progress=False)
    after = trimesh.load(DataSet(tmp_path / "mine").mesh("inward-p0")).extents.max()
    assert before == pytest.approx(0.08, abs=1e-5) and after == pytest.approx(0.07, abs=1e-5)
