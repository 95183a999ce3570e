"""The smoke profile's train -> evaluate -> report stages (run once per session through the
real `dvc repro` by the smoke_repo fixture), read back from the files, the MLflow store and
the Rerun recordings; then the user entry points on its trained model."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import numpy as np
import pytest

from l2g.data.dataset import DataSet, read_npz, view_points
from l2g.tracking.recording import entity_paths, verify_rrd
from tests.conftest import SMOKE_DATA, SMOKE_PARAMS, SMOKE_REPORTS, run

pytestmark = pytest.mark.slow
RUN = "l2g-0"
ROOTS = ("--data-root", str(SMOKE_DATA))  # the smoke profile's runs
KS = ("10", "30", "50", "100")


def test_metrics_files_follow_the_contract(smoke_repo: Path):
    for test_set, name in (("synthetic", "synthetic-test"), ("external", "external")):
        m = json.loads(
            (smoke_repo / SMOKE_REPORTS / "metrics" / f"{RUN}-{test_set}.json").read_text()
        )
        assert m["model"] == "l2g" and m["encoder"] == "pointnet2" and m["variant"] == "full"
        assert m["seed"] == 0 and m["fraction"] == 1.0 and m["test_set"] == name
        assert m["views"] > 0 and 0 <= m["views_without_grasps"] <= m["views"]
        for key in ("sim_success", "rule_success", "coverage", "rule_success_strict"):
            assert set(m[key]) == set(KS)
            for v in m[key].values():
                assert v is None or 0.0 <= v <= 1.0
        assert set(m["inference_ms"]) == {"min", "median", "max"}
        assert m["inference_ms"]["min"] <= m["inference_ms"]["median"] <= m["inference_ms"]["max"]
        assert m["simulated"] > 0 and m["sim_estimated"] is False
        zero = m["counted_as_zero"]["sim_success"]["10"]
        left = m["sim_success"]["10"]
        assert zero <= left + 1e-9  # counting abstentions as zero never raises the mean


def test_prediction_files_are_sorted_and_simulated(smoke_repo: Path):
    folder = smoke_repo / SMOKE_DATA / "eval" / RUN / "synthetic" / "predictions"
    files = sorted(folder.glob("*.npz"))
    ds = DataSet(smoke_repo / SMOKE_DATA / "synthetic")
    views = sum(len(read_npz(ds.views(o["id"]))["offsets"]) - 1 for o in ds.objects("test"))
    assert len(files) == views
    for path in files:
        p = read_npz(path, ("centres", "quaternions_wxyz", "widths", "scores", "sim_outcome"))
        assert (np.diff(p["scores"]) <= 0).all()
        assert (p["widths"] < 0.085).all() and (p["centres"][:, 2] > 0).all()
        assert p["sim_outcome"].shape == p["scores"].shape and (p["sim_outcome"] >= 0).all()
        assert np.allclose(np.linalg.norm(p["quaternions_wxyz"], axis=1), 1.0)


def test_tables_have_the_l2g_and_random_rows(smoke_repo: Path):
    text = (smoke_repo / SMOKE_REPORTS / "tables.md").read_text()
    assert "Table I" in text and "Table II" in text and "Profile `smoke`" in text
    assert "| L2G |" in text and "| random candidates |" in text
    with (smoke_repo / SMOKE_REPORTS / "tables.csv").open() as f:
        rows = list(csv.DictReader(f))
    keys = {(r["table"], r["model"], r["metric"], r["k"]) for r in rows}
    for k in KS:
        assert ("Table I", "l2g", "sim_success", k) in keys
        assert ("Table II", "l2g", "coverage", k) in keys
    assert ("Table I", "random candidates", "sim_success", "") in keys


def test_runs_are_in_mlflow(smoke_repo: Path):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{smoke_repo / 'mlflow.db'}")
    exp = client.get_experiment_by_name("main")
    assert exp is not None
    assert exp.artifact_location == (smoke_repo / "mlartifacts" / "main").as_uri()
    runs = {r.info.run_name: r for r in client.search_runs([exp.experiment_id])}
    train, evaluate = runs[f"train-{RUN}"], runs[f"evaluate-{RUN}"]
    for r in (train, evaluate):
        assert r.info.status == "FINISHED"
        tags = r.data.tags
        assert tags["model"] == "l2g" and tags["seed"] == "0" and tags["study"] == "main"
        assert tags["dvc_stage"] in (f"train@{RUN}", f"evaluate@{RUN}")
        assert tags["git_commit"] and "params_hash" in tags and "dvc_exp_name" in tags
    assert "train.lr" in train.data.params and "model.points" in train.data.params
    history = client.get_metric_history(train.info.run_id, "loss")
    assert len(history) >= 2 and all(np.isfinite(h.value) for h in history)
    for name in ("sigma", "cls_acc", "cls_recall", "t", "val_loss"):
        assert name in train.data.metrics, name
    arts = {a.path for a in client.list_artifacts(train.info.run_id, "checkpoint")}
    assert "checkpoint/checkpoint.pt" in arts
    assert "synthetic/sim_success_10" in evaluate.data.metrics
    arts = {a.path for a in client.list_artifacts(evaluate.info.run_id, "recording")}
    assert f"recording/{RUN}-synthetic.rrd" in arts


def test_recordings_verify(smoke_repo: Path):
    folder = smoke_repo / SMOKE_REPORTS / "recordings"
    for name in (f"{RUN}-synthetic.rrd", f"{RUN}-external.rrd", f"train-{RUN}.rrd"):
        verify_rrd(folder / name)
    paths = entity_paths(folder / f"{RUN}-synthetic.rrd")
    assert {"cloud", "grasps/top_010", "grasps/top_100"} <= paths
    assert "train/loss" in entity_paths(folder / f"train-{RUN}.rrd")


def test_training_report(smoke_repo: Path):
    t = json.loads((smoke_repo / SMOKE_REPORTS / "train" / f"{RUN}.json").read_text())
    assert t["steps"] == 12 and t["train_views"] > 0
    assert [s for s, _ in t["sigma"]] == sorted(s for s, _ in t["sigma"])
    assert t["sigma"][-1][1] < t["sigma"][0][1]  # the temperature falls


def _test_cloud(smoke_repo: Path) -> np.ndarray:
    ds = DataSet(smoke_repo / SMOKE_DATA / "synthetic")
    obj = ds.objects("test")[0]
    return view_points(read_npz(ds.views(obj["id"])), 0)


@pytest.mark.parametrize("suffix", [".npy", ".xyz", ".ply"])
def test_predict_cli_round_trip(smoke_repo: Path, tmp_path: Path, suffix: str):
    points = _test_cloud(smoke_repo)
    cloud = tmp_path / f"cloud{suffix}"
    if suffix == ".npy":
        np.save(cloud, points)
    elif suffix == ".xyz":
        np.savetxt(cloud, points)
    else:
        import trimesh

        trimesh.PointCloud(points).export(cloud)
    out = run(
        ["l2g-exp", "predict", str(cloud), "--model", RUN, "--score-min", "0", "--rrd",
         str(tmp_path / "p.rrd"), "--device", "cpu", *ROOTS],
        smoke_repo,
    )  # fmt: skip
    assert "grasps in" in out.stdout
    doc = json.loads((tmp_path / "cloud.grasps.json").read_text())
    arrays = read_npz(tmp_path / "cloud.grasps.npz")
    assert len(doc["grasps"]) == len(arrays["scores"]) > 0
    g = doc["grasps"][0]
    pose = np.array(g["table"]["pose"])
    assert np.allclose(pose[:3, 3], g["table"]["centre"], atol=1e-5)
    swapped = np.array(g["table"]["pose_fingers_swapped"])
    assert np.allclose(swapped[:3, 0], -pose[:3, 0], atol=1e-5)
    assert np.allclose(swapped[:3, 2], pose[:3, 2], atol=1e-5)
    hand = np.array(g["table"]["hand_pose"])
    assert np.allclose(hand[:3, 3] - pose[:3, 3], 0.015 * pose[:3, 2], atol=1e-5)
    verify_rrd(tmp_path / "p.rrd")


def test_predict_in_a_camera_frame(smoke_repo: Path, tmp_path: Path):
    """The object on a table seen from a camera: grasps in both frames, consistent."""
    rng = np.random.default_rng(0)
    obj = _test_cloud(smoke_repo)
    table = np.c_[rng.uniform(-0.3, 0.3, (8000, 2)), rng.normal(0, 0.0005, 8000)]
    scene = np.concatenate([obj, table])
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])  # camera tilted 45 degrees
    cam = (scene - [0.02, -0.01, 0.5]) @ rot  # world -> camera coordinates
    cloud = tmp_path / "scene.npy"
    np.save(cloud, cam)
    run(["l2g-exp", "predict", str(cloud), "--model", RUN, "--score-min", "0", "--camera-frame",
         "--device", "cpu", "--data-root", str(SMOKE_DATA)], smoke_repo)  # fmt: skip
    arrays = read_npz(tmp_path / "scene.grasps.npz")
    t = arrays["table_to_camera"]
    assert np.allclose(t[None] @ arrays["table_pose"], arrays["camera_pose"], atol=1e-9)
    assert (arrays["centres"][:, 2] > 0).all()


def test_predict_rejects_bad_clouds(smoke_repo: Path, tmp_path: Path):
    bad = tmp_path / "nan.npy"
    pts = _test_cloud(smoke_repo).copy()
    pts[3] = np.nan
    np.save(bad, pts)
    proc = _fails(["l2g-exp", "predict", str(bad), "--model", RUN, *ROOTS], smoke_repo)
    assert "nan.npy" in proc.stderr and "NaN or infinite" in proc.stderr
    few = tmp_path / "few.npy"
    np.save(few, pts[:5])
    assert (
        "few.npy"
        in _fails(["l2g-exp", "predict", str(few), "--model", RUN, *ROOTS], smoke_repo).stderr
    )
    proc = _fails(["l2g-exp", "predict", str(few), "--model", "nowhere", *ROOTS], smoke_repo)
    assert "no checkpoint found" in proc.stderr


def _fails(cmd: list[str], cwd: Path):
    import subprocess

    from tests.conftest import tool_env

    proc = subprocess.run(cmd, cwd=cwd, env=tool_env(), capture_output=True, text=True)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    return proc


def test_bench_infer_json(smoke_repo: Path):
    out = run(
        ["l2g-exp", "bench", "infer", "--json", "--views", "1", "--profile", "smoke"], smoke_repo
    )
    result = json.loads(out.stdout)
    assert set(result) == {"l2g", "gpnet", "l2g_deco", "gpnet_deco"}
    for name, timing in result.items():
        assert {"median_ms", "min_ms", "max_ms", "points", "weights"} <= set(timing)
        assert timing["points"] == 512 and timing["min_ms"] > 0
        # the smoke profile's trained checkpoints, not fresh weights
        assert timing["weights"].endswith(f"{SMOKE_DATA}/runs/{name}-0/checkpoint.pt"), timing


def test_view_without_display(smoke_repo: Path):
    env_display = {k: os.environ.pop(k) for k in ("DISPLAY", "WAYLAND_DISPLAY") if k in os.environ}
    try:
        rrd = smoke_repo / SMOKE_REPORTS / "recordings" / f"{RUN}-synthetic.rrd"
        proc = _fails(["l2g-exp", "view", str(rrd)], smoke_repo)
        assert "display" in proc.stderr
    finally:
        os.environ.update(env_display)


def test_deco_models_pretraining_and_their_rows(smoke_repo: Path):
    pre = json.loads((smoke_repo / SMOKE_REPORTS / "pretrain" / "deco.json").read_text())
    assert pre["steps"] == 4 and pre["shapes"] == 16
    for when in ("before", "after"):
        assert pre[when]["noise"] > 0 and 0.0 <= pre[when]["view_match"] <= 1.0
    verify_rrd(smoke_repo / SMOKE_REPORTS / "recordings" / "pretrain-deco.rrd")
    t = json.loads((smoke_repo / SMOKE_REPORTS / "train" / "l2g_deco-0.json").read_text())
    assert t["encoder"] == {**t["encoder"], "kind": "deco", "init": "pretrained", "frozen": True}
    for test_set in ("synthetic", "external"):
        m = json.loads(
            (smoke_repo / SMOKE_REPORTS / "metrics" / f"l2g_deco-0-{test_set}.json").read_text()
        )
        assert (m["model"], m["encoder"], m["encoder_init"]) == ("l2g_deco", "deco", "pretrained")
    text = (smoke_repo / SMOKE_REPORTS / "tables.md").read_text()
    assert "| L2G+DeCo |" in text
    assert "## DeCo pretraining" in text and "measured by the authors" in text
    assert text.index("| L2G |") < text.index("| L2G+DeCo |")

    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{smoke_repo / 'mlflow.db'}")
    exp = client.get_experiment_by_name("main")
    runs = {r.info.run_name: r for r in client.search_runs([exp.experiment_id])}
    assert runs["pretrain-deco"].data.tags["dvc_stage"] == "pretrain_deco"
    assert "val_view_match" in runs["pretrain-deco"].data.metrics
    assert runs["train-l2g_deco-0"].data.tags["dvc_stage"] == "train_deco@l2g_deco-0"
    assert runs["train-l2g_deco-0"].data.tags["encoder"] == "deco"


def test_gpnet_models_are_trained_evaluated_and_tabled(smoke_repo: Path):
    for model, encoder in (("gpnet", "pointnet2"), ("gpnet_deco", "deco")):
        t = json.loads((smoke_repo / SMOKE_REPORTS / "train" / f"{model}-0.json").read_text())
        assert t["steps"] == 12 and np.isfinite(t["final"]["loss"])
        assert "antipodal" in t["final"] and t["sigma"] == []
        for test_set in ("synthetic", "external"):
            m = json.loads(
                (smoke_repo / SMOKE_REPORTS / "metrics" / f"{model}-0-{test_set}.json").read_text()
            )
            assert m["model"] == model and m["encoder"] == encoder
            share = m["proposals_per_view"]["capped_share"]  # the smoke profile caps at 2000
            assert m["proposals_per_view"]["max"] > 0 and 0.0 <= share < 1.0
    text = (smoke_repo / SMOKE_REPORTS / "tables.md").read_text()
    assert "| GPNet |" in text and "| GPNet+DeCo |" in text


def test_timing_study_times_every_model_on_the_same_clouds(smoke_repo: Path):
    timing = json.loads((smoke_repo / SMOKE_REPORTS / "timing.json").read_text())
    models = {"l2g", "gpnet", "l2g_deco", "gpnet_deco"}
    variants = {"l2g.fps"}  # the ablation's (the smoke profile's one variant), at its budget
    assert set(timing["models"]) == models | variants and timing["test_set"] == "synthetic-test"
    for key in variants:
        entry = timing["models"][key]
        assert (entry["model"], entry["variant"], entry["steps"]) == ("l2g", key[4:], 6)
    ds = DataSet(smoke_repo / SMOKE_DATA / "synthetic")
    first = {f"{o['id']}/view_0" for o in ds.objects("test")}
    assert first <= set(timing["views"]) and len(timing["views"]) == timing["clouds"]
    for model, r in timing["models"].items():
        assert 0 < r["min_ms"] <= r["median_ms"] <= r["max_ms"], model
    for model in ("gpnet", "gpnet_deco"):  # every proposal scored: no cap in this study
        r = timing["models"][model]
        assert r["capped"] == 0 and r["proposals"]["min"] > 0
    m = json.loads((smoke_repo / SMOKE_REPORTS / "metrics" / "gpnet-0-synthetic.json").read_text())
    assert m["proposal_cap"] == 2000 and m["views_per_object"] == 0
    text = (smoke_repo / SMOKE_REPORTS / "tables.md").read_text()
    assert "## Time complexity" in text and "no cap" in text
    section = text[text.index("## Time complexity") :]
    assert "| GPNet |" in section and "| L2G |" in section
    with (smoke_repo / SMOKE_REPORTS / "tables.csv").open() as f:
        keys = {(r["table"], r["model"], r["metric"]) for r in csv.DictReader(f)}
    assert ("Timing", "gpnet", "inference_ms_max") in keys

    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{smoke_repo / 'mlflow.db'}")
    exp = client.get_experiment_by_name("timing")
    runs = {r.info.run_name: r for r in client.search_runs([exp.experiment_id])}
    assert set(runs) == {f"timing-{m}-0" for m in models | variants}
    tags = runs["timing-gpnet-0"].data.tags
    assert tags["study"] == "timing" and tags["model"] == "gpnet" and tags["fraction"] == "1.0"
    assert "max_ms" in runs["timing-gpnet-0"].data.metrics


def test_views_per_object_takes_the_first_views(smoke_repo: Path):
    from l2g.data.dataset import test_objects
    from l2g.evaluation.evaluate import predict_set

    ds, objects = test_objects(smoke_repo / SMOKE_DATA, "synthetic")
    calls = []

    def predictor(points: np.ndarray, rng: np.random.Generator, **rule: bool) -> str:
        calls.append(len(points))  # rule: the set's cleaning (shelf, crop), as Predictor takes
        return "prediction"

    every = predict_set(predictor, ds, objects, seed=0, warmup=0)
    first = predict_set(predictor, ds, objects, seed=0, warmup=0, views_per_object=1)
    assert len(every) == 2 * len(objects)  # the smoke profile renders 2 views per object
    assert [(o["id"], v) for o, v, _, _ in first] == [(o["id"], 0) for o in objects]
    assert all(p == "prediction" for _, _, p, _ in first)


def test_claims_and_figures_are_written(smoke_repo: Path):
    from l2g.report.paper_claims import NOT_REPRODUCED, PAPER_CLAIMS, TIMING_CLAIMS

    text = (smoke_repo / SMOKE_REPORTS / "claims.md").read_text()
    assert "Profile `smoke`" in text and "## Not reproduced" in text
    for claim in (*PAPER_CLAIMS, *TIMING_CLAIMS):
        assert claim.text in text, claim.id
    for what, _ in NOT_REPRODUCED:
        assert what in text
    rows = [line for line in text.splitlines() if line.startswith("| L2G beats GPNet at every")]
    assert rows and any(v in rows[0] for v in ("holds", "does not hold", "inconclusive"))
    quarter = next(line for line in text.splitlines() if "0.25 of the data" in line)
    assert "not measured" in quarter  # the smoke profile's only fraction is 0.5
    timing = json.loads((smoke_repo / SMOKE_REPORTS / "timing.json").read_text())
    assert all(len(r["ms"]) == timing["clouds"] for r in timing["models"].values())
    figures = smoke_repo / SMOKE_REPORTS / "figures"
    names = {p.name for p in figures.glob("*.png")}
    assert {"success_coverage-synthetic.png", "success_coverage-external.png"} <= names
    assert "qualitative-external.png" in names
    for path in figures.glob("*.png"):
        assert path.read_bytes()[:4] == b"\x89PNG"
    verify_rrd(smoke_repo / SMOKE_REPORTS / "recordings" / "qualitative-external.rrd")


def test_every_study_is_trained_evaluated_tracked_and_drawn(smoke_repo: Path):
    from mlflow.tracking import MlflowClient

    from l2g.params import load_config
    from l2g.studies.runs import study_runs
    from l2g.training.checkpoints import load_checkpoint

    config = load_config(smoke_repo / SMOKE_PARAMS)
    runs = study_runs(config)
    assert {r.study for r in runs} == {"reference", "ablation", "robustness", "fractions"}
    client = MlflowClient(tracking_uri=f"sqlite:///{smoke_repo / 'mlflow.db'}")
    for study_run in runs:
        name = study_run.name(0)
        m = json.loads(
            (smoke_repo / SMOKE_REPORTS / "metrics" / f"{name}-synthetic.json").read_text()
        )
        want = study_run.fields(config)
        assert {k: m[k] for k in want} == want and m["test_set"] == "synthetic-test", name
        assert not (smoke_repo / SMOKE_REPORTS / "metrics" / f"{name}-external.json").exists()
        t = json.loads((smoke_repo / SMOKE_REPORTS / "train" / f"{name}.json").read_text())
        assert t["steps"] == want["steps"] and t["study"] == study_run.study, name
    ref = load_checkpoint(smoke_repo / SMOKE_DATA / "runs" / "l2g.ref-0" / "checkpoint.pt")
    assert ref["step"] == config.studies.steps == 6  # its own run, annealed within its steps
    half = json.loads((smoke_repo / SMOKE_REPORTS / "train" / "gpnet.f0.5-0.json").read_text())
    assert half["steps"] == 6 and half["fraction"] == 0.5  # half of 12, the floor 6

    for study in ("ablation", "robustness", "fractions"):
        exp = client.get_experiment_by_name(study)
        found = {r.info.run_name: r.data.tags for r in client.search_runs([exp.experiment_id])}
        keys = {r.key for r in runs if r.study == study}
        keys |= {r.key for r in runs if r.study == "reference"} if study != "fractions" else set()
        assert {f"evaluate-{k}-0" for k in keys} <= set(found), study
        for tags in found.values():
            assert tags["study"] in (study, "reference"), study
            assert {"model", "variant", "seed", "fraction"} <= set(tags), study
    figures = smoke_repo / SMOKE_REPORTS / "figures"
    for name in ("ablation", "sweep-m", "sweep-nn", "fractions"):
        assert (figures / f"{name}.png").stat().st_size > 10_000, name
    text = (smoke_repo / SMOKE_REPORTS / "tables.md").read_text()
    assert "## Studies" in text and "L2G (FPS)" in text
    claims = (smoke_repo / SMOKE_REPORTS / "claims.md").read_text()
    assert "FPS in place of the learned sampler" in claims and "M 12" in claims


def test_validate_evaluates_the_validation_objects_and_writes_nothing(
    smoke_repo: Path, tmp_path: Path
):
    ds = DataSet(smoke_repo / SMOKE_DATA / "synthetic")
    val = ds.objects("val")
    views = sum(len(read_npz(ds.views(o["id"]), ("offsets",))["offsets"]) - 1 for o in val)
    before = sorted(p for p in (smoke_repo / SMOKE_REPORTS).rglob("*"))
    checkpoint = SMOKE_DATA / "runs" / RUN / "checkpoint.pt"
    proc = run(["l2g-exp", "validate", str(checkpoint), "--json", "--profile", "smoke"], smoke_repo)
    out = json.loads(proc.stdout)
    assert out["model"] == "l2g" and out["step"] == 12 and val
    assert out["views"] == views  # the smoke profile evaluates every view (views_per_object 0)
    for k in KS:
        ok, zero = out["sim_success"][k], out["sim_success_zero"][k]
        assert zero is not None and 0 <= zero <= (ok if ok is not None else 0) + 1e-9
    assert sorted(p for p in (smoke_repo / SMOKE_REPORTS).rglob("*")) == before
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert (
        "bad.pt"
        in _fails(["l2g-exp", "validate", str(bad), "--profile", "smoke"], smoke_repo).stderr
    )


def test_the_authors_threshold_is_the_prefix_of_the_calibrated_predictions(smoke_repo: Path):
    """One evaluation at a low threshold with `also_at` gives, for the higher threshold, what
    a separate evaluation at it gives: the same predictions cut, the same simulations."""
    from dataclasses import replace

    from l2g.evaluation.evaluate import Predictor, calibrate, evaluate_set
    from l2g.params import load_config
    from l2g.training.checkpoints import model_from_checkpoint

    config = load_config(smoke_repo / SMOKE_PARAMS)
    net, model_cfg, _ = model_from_checkpoint(
        smoke_repo / SMOKE_DATA / "runs" / RUN / "checkpoint.pt", "l2g", "cpu"
    )
    ecfg = replace(config.evaluate, views_per_object=2, warmup=0)
    folder = smoke_repo / SMOKE_DATA / "eval" / RUN / "synthetic" / "predictions"
    best = [read_npz(p, ("scores",))["scores"] for p in sorted(folder.glob("*.npz"))]
    best = sorted(float(s[0]) for s in best if len(s))
    high = best[len(best) // 2]  # about half of the views keep no grasp this high
    args = (smoke_repo / SMOKE_DATA, "synthetic", ecfg, config.train.visible_radius)
    low, _, _ = evaluate_set(Predictor(net, model_cfg, 0.0), *args, also_at=high)
    alone, _, _ = evaluate_set(Predictor(net, model_cfg, high), *args)
    cut = low["authors_threshold"]
    assert cut["score_min"] == high and alone["score_min"] == high and low["score_min"] == 0.0
    assert cut["views_without_grasps"] == alone["views_without_grasps"] > 0
    assert low["views_without_grasps"] < alone["views_without_grasps"]
    for name in ("sim_success", "rule_success", "coverage", "coverage_strict"):
        assert cut[name] == alone[name]
        assert cut["counted_as_zero"][name] == alone["counted_as_zero"][name]
    assert cut["grasps_per_view"] == alone["grasps_per_view"]
    # calibrated on the validation views, never above the authors' threshold
    out = calibrate(Predictor(net, model_cfg, 0.9), smoke_repo / SMOKE_DATA, "synthetic",
                    replace(ecfg, score_min=0.5))  # fmt: skip
    assert out["split"] == "synthetic-val" and out["threshold"] <= 0.5
    assert out["empty_share"][f"{out['threshold']:.2f}"] <= 0.1 or out["threshold"] == 0.0
    metrics = json.loads(
        (smoke_repo / SMOKE_REPORTS / "metrics" / f"{RUN}-synthetic.json").read_text()
    )
    assert metrics["calibration"]["threshold"] == metrics["score_min"] == 0.0  # smoke: score_min 0
    gpnet = json.loads(
        (smoke_repo / SMOKE_REPORTS / "metrics" / "gpnet-0-synthetic.json").read_text()
    )
    assert gpnet["calibration"] is None and gpnet["score_min"] == config.evaluate.score_min
    # the block beside is at the authors' 0.5 whatever the profile's evaluate.score_min (0)
    assert (
        metrics["authors_threshold"]["score_min"] == gpnet["authors_threshold"]["score_min"] == 0.5
    )
    # per object: its category, its mesh, its views counted as zero (the claims' units)
    entry = next(iter(metrics["objects"].values()))
    assert entry["category"] in config.objects.synthetic.categories
    assert len(entry["per_view"]["sim_success"]["10"]) == len(entry["view_ids"]) == entry["views"]
    external = json.loads(
        (smoke_repo / SMOKE_REPORTS / "metrics" / f"{RUN}-external.json").read_text()
    )
    meshes = [e["mesh"] for e in external["objects"].values()]
    assert all(m.startswith("pybullet_data/") for m in meshes)


def test_main_runs_are_checked_for_their_plateau_on_the_validation_objects(smoke_repo: Path):
    """The plateau check evaluated every main run on the validation objects at its last
    checkpoint at or before 3/4 of its steps (5 of 12) and at its end; the study runs not."""
    ds = DataSet(smoke_repo / SMOKE_DATA / "synthetic")
    views = 2 * len(ds.objects("val"))  # every view: the smoke profile's views_per_object 0
    for model in ("l2g", "gpnet", "l2g_deco", "gpnet_deco"):
        t = json.loads((smoke_repo / SMOKE_REPORTS / "train" / f"{model}-0.json").read_text())
        plateau = t["plateau"]
        assert [p["step"] for p in plateau["points"]] == [5, 12], model
        assert plateau["views"] == views and plateau["flat_within"] == 0.03
        for p in plateau["points"]:
            assert 0.0 <= p["success_zero"] <= 1.0 and 0 <= p["views_without_grasps"] <= views
        change = plateau["points"][1]["success_zero"] - plateau["points"][0]["success_zero"]
        assert plateau["last_quarter_change"] == pytest.approx(change, abs=1e-4)
        kept = json.loads(
            (smoke_repo / SMOKE_DATA / "runs" / f"{model}-0" / "plateau.json").read_text()
        )
        assert kept["steps"] == [5, 12]
    ref = json.loads((smoke_repo / SMOKE_REPORTS / "train" / "l2g.ref-0.json").read_text())
    assert "plateau" not in ref
    text = (smoke_repo / SMOKE_REPORTS / "tables.md").read_text()
    assert "val success@10 at 3/4 -> end (last quarter)" in text and "Plateau check" in text
