"""Training examples, the batch schedule, a tiny overfit, checkpoints and resume."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

import l2g.training.build as BU
import l2g.training.checkpoints as CK
import l2g.training.examples as EX
import l2g.training.precompute as PC
import l2g.training.train as T
from l2g.config import (
    Config,
    DeCoModelConfig,
    EncoderConfig,
    GPNetModelConfig,
    L2GModelConfig,
    ModelConfig,
    PretrainConfig,
    TrainConfig,
)
from l2g.data.dataset import DataSet
from l2g.data.render import visible_contacts
from l2g.io import write_npz

TINY_MODEL = ModelConfig(
    points=256,
    encoder=EncoderConfig(npoint_factor=0.125, width_factor=0.25),
    l2g=L2GModelConfig(m=16, nn=8),
)
TINY_DECO = dataclasses.replace(
    TINY_MODEL, deco=DeCoModelConfig(width_factor=0.25, k_local=4, k_global=6)
)
TINY_GPNET = dataclasses.replace(
    TINY_MODEL, gpnet=GPNetModelConfig(region_width=8, train_proposals=40, grasp_samples=16)
)
TINY_TRAIN = TrainConfig(
    steps=6,
    batch_size=2,
    lr_halve_every=3,
    t_lr=0.05,
    checkpoint_every=2,
    log_every=1,
    classifier_grasps=32,
    device="cpu",
)


def box_view(rng: np.random.Generator, n: int = 3000) -> np.ndarray:
    """Points on the visible faces (+x, -x, +y, top) of a 6 x 4 x 10 cm box on the table."""
    face = rng.integers(0, 4, n)
    u, v = rng.uniform(-1, 1, n), rng.uniform(0, 1, n)
    pts = np.zeros((n, 3))
    pts[face == 0] = np.c_[np.full(n, 0.03), 0.02 * u, 0.1 * v][face == 0]
    pts[face == 1] = np.c_[np.full(n, -0.03), 0.02 * u, 0.1 * v][face == 1]
    pts[face == 2] = np.c_[0.03 * u, np.full(n, 0.02), 0.1 * v][face == 2]
    pts[face == 3] = np.c_[0.03 * u, 0.02 * (2 * v - 1), np.full(n, 0.1)][face == 3]
    return pts


def box_grasps(rng: np.random.Generator, n: int = 40) -> dict[str, np.ndarray]:
    """Pairs across x at random heights; the lower half succeed."""
    z = rng.uniform(0.01, 0.09, n)
    y = rng.uniform(-0.015, 0.015, n)
    contacts = np.stack([np.c_[np.full(n, 0.03), y, z], np.c_[np.full(n, -0.03), y, z]], axis=1)
    return {"contacts": contacts, "cos": rng.uniform(-1, 1, n), "success": z < 0.05}


def test_view_example_targets_positives_and_classifier_pool():
    rng = np.random.default_rng(0)
    grasps = box_grasps(rng)
    ex = EX.view_example("box", 0, box_view(rng), grasps, 512, seed=0, radius=0.0035)
    scale = np.array([0.11, 0.11, 0.22])
    assert ex.cloud.shape == (512, 3) and ex.cloud.dtype == np.float32
    # a grasp appears once per contact order whose first contact is visible
    visible = visible_contacts(ex.cloud * scale, grasps["contacts"], 0.0035)
    assert 0 < visible.sum() < visible.size  # some contacts are hidden by the sparse cloud
    assert len(ex.pos_c1) == visible[grasps["success"]].sum()
    assert len(ex.cls_c1) == visible.sum()
    assert ex.cls_label.sum() == len(ex.pos_c1)
    assert np.allclose(np.linalg.norm((ex.pos_c1 - ex.pos_c2) * scale, axis=1), 0.06, atol=1e-6)
    pos_m = ex.pos_c1 * scale
    assert (pos_m[:, 2] < 0.05 + 1e-6).all()  # only the successful (low) grasps
    # the targets are cloud points within 3.5 mm of a positive contact
    targets_m = ex.targets * scale
    d = np.linalg.norm(targets_m[:, None] - pos_m[None], axis=-1).min(1)
    assert len(targets_m) > 0 and (d <= 0.0035 + 1e-6).all()


def test_view_without_visible_positive_is_left_out():
    rng = np.random.default_rng(1)
    grasps = box_grasps(rng)
    grasps["contacts"][:, :, 0] *= 3  # contacts 9 cm out: nowhere near the cloud
    assert EX.view_example("box", 0, box_view(rng), grasps, 256, 0, 0.0035) is None
    grasps = box_grasps(rng)
    grasps["success"][:] = False
    assert EX.view_example("box", 0, box_view(rng), grasps, 256, 0, 0.0035) is None


def test_classifier_draw_share():
    rng = np.random.default_rng(0)
    ex = EX.view_example("box", 0, box_view(rng), box_grasps(rng), 256, 0, 0.0035)
    idx = EX.classifier_draw(ex, 1000, 0.3, np.random.default_rng(0))
    assert len(idx) == 1000 and ex.cls_label[idx].sum() == 300
    ex.cls_label[:] = True  # no negatives: all drawn from the positives
    assert EX.classifier_draw(ex, 50, 0.3, np.random.default_rng(0)).size == 50


def test_batch_schedule_is_a_function_of_the_step():
    objects = [[f"o{i}v{v}" for v in range(3)] for i in range(5)]
    full = EX.batch_schedule(objects, 3, seed=0, start_step=0)
    first = [next(full) for _ in range(7)]
    resumed = EX.batch_schedule(objects, 3, seed=0, start_step=4)
    assert [next(resumed) for _ in range(3)] == first[4:]
    # each epoch visits every object once
    flat = [x for b in first for x in b][:5]
    assert sorted(x.split("v")[0] for x in flat) == [f"o{i}" for i in range(5)]


def test_tiny_model_overfits_one_object():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    ex = EX.view_example("box", 0, box_view(rng), box_grasps(rng), 256, 0, 0.0035)
    net = BU.build_model("l2g", TINY_MODEL)
    PC.precompute_indices(net, [ex])
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    cfg = dataclasses.replace(TINY_TRAIN, classifier_grasps=32)

    def gap(sampled: torch.Tensor) -> float:
        """Mean distance (normalised units) of the sampled points to the nearest target."""
        t = torch.from_numpy(ex.targets)
        return torch.cdist(sampled[0], t).min(-1).values.mean().item()

    first = last = None
    for step in range(120):
        batch = EX.collate([ex, ex], cfg, np.random.default_rng(step), torch.device("cpu"), 8)
        out = net.forward_train(
            batch["cloud"], batch["cls_c1"], batch["cls_c2"], batch["cls_cos"],
            batch["indices"], batch["cls_neighbours"],
        )  # fmt: skip
        loss, parts = T.l2g_loss(out, batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        values = {k: v.item() for k, v in parts.items()} | {"gap": gap(out["sampled"].detach())}
        first = first or values
        last = values
    assert last["cc"] < 0.3 * first["cc"]
    assert last["gap"] < 0.5 * first["gap"]
    assert last["centre"] < 0.5 * first["centre"] and last["bce"] < 0.2 * first["bce"]


@pytest.fixture()
def tiny_data(tmp_path: Path) -> Path:
    """data/synthetic with 3 train boxes and 1 val box, 2 views each."""
    ds = DataSet(tmp_path / "data" / "synthetic")
    objects = []
    for i, split in enumerate(["train", "train", "train", "val"]):
        rng = np.random.default_rng(i)
        obj_id = f"box-{i}"
        views = [box_view(rng, 2000), box_view(rng, 2500)]
        write_npz(
            ds.views(obj_id),
            points=np.concatenate(views).astype(np.float32),
            offsets=np.array([0, 2000, 4500]),
        )
        write_npz(ds.grasps(obj_id), **box_grasps(rng))
        box = trimesh.creation.box((0.06, 0.04, 0.1))
        box.apply_translation((0, 0, 0.05))
        ds.mesh(obj_id).parent.mkdir(parents=True, exist_ok=True)
        box.export(ds.mesh(obj_id))
        objects.append({"id": obj_id, "category": "cuboid", "split": split})
    ds.write_manifest({"objects": objects, "skipped": []})
    return tmp_path / "data"


def tiny_config(**train) -> Config:
    return Config(model=TINY_MODEL, train=dataclasses.replace(TINY_TRAIN, **train))


def test_training_is_deterministic_and_resumes_exactly(tiny_data: Path, tmp_path, monkeypatch):
    cfg = tiny_config()
    a = T.train(cfg, "l2g", 0, tiny_data, tmp_path / "a", progress=False)
    b = T.train(cfg, "l2g", 0, tiny_data, tmp_path / "b", progress=False)
    wa = CK.load_checkpoint(a.checkpoint)["state_dict"]
    wb = CK.load_checkpoint(b.checkpoint)["state_dict"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert [r["step"] for r in a.history] == list(range(1, 7))
    assert "val_loss" in a.history[1] and "sigma" in a.history[0]

    save = T.save_checkpoint

    def save_then_stop(path, payload):
        save(path, payload)
        if payload["step"] == 4:
            raise KeyboardInterrupt

    monkeypatch.setattr(T, "save_checkpoint", save_then_stop)
    with pytest.raises(KeyboardInterrupt):
        T.train(cfg, "l2g", 0, tiny_data, tmp_path / "c", progress=False)
    assert CK.load_checkpoint(tmp_path / "c" / "checkpoint.pt")["step"] == 4
    monkeypatch.setattr(T, "save_checkpoint", save)
    c = T.train(cfg, "l2g", 0, tiny_data, tmp_path / "c", progress=False)
    wc = CK.load_checkpoint(c.checkpoint)["state_dict"]
    assert all(torch.equal(wa[k], wc[k]) for k in wa)
    assert c.history == a.history[:4] + c.history[4:] and len(c.history) == 6
    assert [r["loss"] for r in c.history] == pytest.approx([r["loss"] for r in a.history])

    other = T.train(tiny_config(lr=2e-4), "l2g", 0, tiny_data, tmp_path / "c", progress=False)
    assert other.history[0]["step"] == 1  # another config: started over, not resumed
    assert a.report["train_views"] == 6 and a.report["sigma"][0][0] == 1


def test_a_resume_mid_window_logs_what_an_uninterrupted_run_logs(
    tiny_data: Path, tmp_path, monkeypatch
):
    cfg = tiny_config(steps=6, log_every=2, checkpoint_every=3)  # step 3: a window half full
    a = T.train(cfg, "l2g", 0, tiny_data, tmp_path / "a", progress=False)
    b = T.train(cfg, "l2g", 0, tiny_data, tmp_path / "b", progress=False)
    assert a.checkpoint.read_bytes() == b.checkpoint.read_bytes()  # no time or run id inside
    side = json.loads((tmp_path / "a.run.json").read_text())
    assert side["step"] == 6 and side["seconds"] > 0
    save = T.save_checkpoint

    def save_then_stop(path, payload):
        save(path, payload)
        if payload["step"] == 3:
            raise KeyboardInterrupt

    monkeypatch.setattr(T, "save_checkpoint", save_then_stop)
    with pytest.raises(KeyboardInterrupt):
        T.train(cfg, "l2g", 0, tiny_data, tmp_path / "c", progress=False)
    monkeypatch.setattr(T, "save_checkpoint", save)
    c = T.train(cfg, "l2g", 0, tiny_data, tmp_path / "c", progress=False)
    assert [r["step"] for r in c.history] == [2, 4, 6]
    for got, want in zip(c.history, a.history, strict=True):
        assert got.keys() == want.keys()
        assert [got[k] for k in want] == pytest.approx([want[k] for k in want], rel=1e-6)


def denormals_kept() -> bool:
    """The CPU keeps float32 denormals (flush-to-zero off): the process's own mode."""
    return (torch.tensor([1e-39]) * 1.0).item() != 0.0


def test_training_flushes_denormals_only_while_it_runs(tiny_data: Path, tmp_path: Path):
    """The mode is process-wide: left on after an in-process training, scipy's cKDTree
    build segfaulted and Embree's ray casting crashes (l2g.device.denormals_flushed)."""
    from l2g.device import denormals_flushed

    assert denormals_kept()
    with denormals_flushed():
        with denormals_flushed():
            assert not denormals_kept()
        assert not denormals_kept()  # the inner block leaves the outer's mode on
    assert denormals_kept()
    seen = []
    T.train(tiny_config(steps=2), "l2g", 0, tiny_data, tmp_path / "run", progress=False,
            on_checkpoint=lambda *_: seen.append(denormals_kept()))  # fmt: skip
    assert seen and not any(seen) and denormals_kept()


def test_checkpoint_round_trip_and_refusals(tiny_data: Path, tmp_path: Path):
    result = T.train(tiny_config(steps=2), "l2g", 0, tiny_data, tmp_path / "run", progress=False)
    net, model_cfg, payload = CK.model_from_checkpoint(result.checkpoint)
    assert model_cfg == TINY_MODEL and payload["step"] == 2
    torch.manual_seed(0)
    cloud = torch.rand(1, 256, 3)
    again, _, _ = CK.model_from_checkpoint(result.checkpoint)
    a, b = net.predict(cloud)[0], again.predict(cloud)[0]
    assert all(torch.equal(a[k], b[k]) for k in a)

    payload = CK.load_checkpoint(result.checkpoint)
    name = next(k for k, v in payload["state_dict"].items() if v.dtype == torch.float32)
    payload["state_dict"][name].view(-1)[0] = 1e-40  # a denormal: slows CPU kernels ~100x
    denormal = tmp_path / "denormal.pt"
    torch.save(payload, denormal)
    flushed, _, _ = CK.model_from_checkpoint(denormal)
    assert flushed.state_dict()[name].view(-1)[0].item() == 0.0

    with pytest.raises(CK.CheckpointError, match="model 'l2g', not 'gpnet'"):
        CK.load_checkpoint(result.checkpoint, "gpnet")
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(CK.CheckpointError, match="garbage.pt: not a torch checkpoint that loads"):
        CK.load_checkpoint(garbage)
    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {}}, foreign)
    with pytest.raises(CK.CheckpointError, match="not an l2g-exp checkpoint"):
        CK.load_checkpoint(foreign)
    payload = CK.load_checkpoint(result.checkpoint)
    payload["model_config"]["l2g"]["nn"] = 12  # weights trained with nn = 8
    wrong = tmp_path / "wrong.pt"
    torch.save(payload, wrong)
    with pytest.raises(CK.CheckpointError, match="do not fit"):
        CK.model_from_checkpoint(wrong)
    payload["model_config"]["l2g"]["unknown"] = 1
    torch.save(payload, wrong)
    with pytest.raises(CK.CheckpointError, match="incompatible model config"):
        CK.model_from_checkpoint(wrong)


def test_dvc_train_and_evaluate_deps_list_the_model_code():
    import yaml

    stages = yaml.safe_load((Path(__file__).parents[1] / "dvc.yaml").read_text())["stages"]
    wanted = {f"l2g/{name}" for name in T.MODEL_CODE}
    for stage in ("train", "evaluate"):
        deps = {d for d in stages[stage]["deps"] if d.startswith("l2g/models")}
        assert deps == wanted, stage
    deco = {f"l2g/{name}" for name in T.DECO_CODE}
    deps = {d for d in stages["train_deco"]["deps"] if d.startswith("l2g/")}
    assert wanted | deco <= deps
    assert "${paths.data}/pretrain/deco.pt" in stages["train_deco"]["deps"]
    assert set(T.train_code("l2g_deco")) - set(T.train_code("l2g")) == set(T.DECO_CODE)
    deps = {d for d in stages["evaluate_deco"]["deps"] if d.startswith("l2g/models")}
    assert deps == wanted | {"l2g/models/deco.py"}


def test_deco_models_train_frozen_from_the_pretrained_weights(tiny_data: Path, tmp_path: Path):
    from l2g.training.pretrain import deco_config, pretrain

    cfg = Config(model=TINY_DECO, train=TINY_TRAIN)
    weights = tmp_path / "deco.pt"
    pre = PretrainConfig(shapes=4, val_shapes=4, points=64, steps=2, batch_size=2, device="cpu")
    pretrain(pre, deco_config(cfg.model), weights, progress=False)
    with pytest.raises(ValueError, match="pretrained"):
        T.train(cfg, "l2g_deco", 0, tiny_data, tmp_path / "x", progress=False)
    a = T.train(cfg, "l2g_deco", 0, tiny_data, tmp_path / "a", progress=False, pretrained=weights)
    start = torch.load(weights, weights_only=True)["state_dict"]
    end = CK.load_checkpoint(a.checkpoint, "l2g_deco")["state_dict"]
    # frozen: the encoder is the pretrained one after training, the heads moved
    assert all(torch.equal(end[f"encoder.{k}"], v) for k, v in start.items())
    assert a.report["encoder"] == {**a.report["encoder"], "kind": "deco", "init": "pretrained"}
    assert a.report["encoder"]["frozen"] and "pretrained" in a.report["encoder"]
    scratch = T.train(cfg, "l2g_deco_scratch", 0, tiny_data, tmp_path / "b", progress=False)
    other = CK.load_checkpoint(scratch.checkpoint, "l2g_deco_scratch")["state_dict"]
    assert not all(torch.equal(other[f"encoder.{k}"], v) for k, v in start.items())
    net, _, _ = CK.model_from_checkpoint(a.checkpoint, "l2g_deco")
    assert type(net.encoder).__name__ == "DeCoEncoder"
    # weights of another DeCo size are refused
    wrong = dataclasses.replace(
        cfg,
        model=dataclasses.replace(
            TINY_DECO, deco=DeCoModelConfig(width_factor=0.5, k_local=4, k_global=6)
        ),
    )
    with pytest.raises(ValueError, match="rerun pretrain_deco"):
        T.train(wrong, "l2g_deco", 0, tiny_data, tmp_path / "c", progress=False, pretrained=weights)


def test_precomputed_features_equal_the_encoder_pass():
    torch.manual_seed(0)
    net = BU.build_model("l2g_deco_scratch", TINY_DECO)
    cloud = torch.rand(2, 256, 3)
    direct = net.point_features(cloud)
    encoded = net.encoder(cloud)
    again = net.point_features(cloud, encoded=encoded)
    for x, y in zip(direct, again, strict=True):
        torch.testing.assert_close(x, y)


def test_gpnet_trains_deterministically_and_predicts(tiny_data: Path, tmp_path: Path):
    from l2g.evaluation.evaluate import Predictor
    from l2g.models.gpnet import GPNet

    cfg = Config(model=TINY_GPNET, train=TINY_TRAIN)
    a = T.train(cfg, "gpnet", 0, tiny_data, tmp_path / "a", progress=False)
    b = T.train(cfg, "gpnet", 0, tiny_data, tmp_path / "b", progress=False)
    wa = CK.load_checkpoint(a.checkpoint, "gpnet")["state_dict"]
    wb = CK.load_checkpoint(b.checkpoint, "gpnet")["state_dict"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)  # deterministic
    first = a.history[0]
    for key in ("loss", "antipodal", "grasp", "angle", "offset", "antipodal_acc", "grasp_acc"):
        assert np.isfinite(first[key]), key
    assert "val_loss" in a.history[1] and "sigma" not in first
    assert a.report["encoder"]["proposal_seconds"] >= 0 and a.report["sigma"] == []
    net, model_cfg, _ = CK.model_from_checkpoint(a.checkpoint, None)  # the model it holds
    assert isinstance(net, GPNet)
    predictor = Predictor(net, model_cfg, score_min=0.0)
    p = predictor(box_view(np.random.default_rng(7)), np.random.default_rng(0))
    assert p.proposals > 0 and p.capped == 0
    assert (np.diff(p.scores) <= 0).all() and (p.widths < 0.085).all()
    np.testing.assert_allclose(p.contacts.mean(axis=1), p.centres, atol=1e-6)


def test_dvc_train_params_name_every_key_that_shapes_a_run():
    import yaml

    stages = yaml.safe_load((Path(__file__).parents[1] / "dvc.yaml").read_text())["stages"]
    per_run = {f.name for f in dataclasses.fields(TrainConfig)} - {"models", "deco_models", "seeds"}
    for stage in ("train", "train_deco"):
        params = set(stages[stage]["params"])
        assert {f"train.{k}" for k in per_run} <= params, stage
        assert not any(p in ("train", "train.models", "train.deco_models") for p in params)
        assert {"model.points", "model.encoder", "model.l2g", "model.gpnet"} <= params
    assert "model.deco" in stages["train_deco"]["params"]


def test_fractions_are_nested_stratified_and_fixed_by_the_data_seed():
    from l2g.data.dataset import fraction_subset

    objects = [
        {"id": f"{c}-{i:03d}", "category": c} for c in ("bowl", "mug", "can") for i in range(8)
    ]
    quarter, half, full = (fraction_subset(objects, f, data_seed=0) for f in (0.25, 0.5, 1.0))
    assert full == objects
    ids = [{o["id"] for o in s} for s in (quarter, half, full)]
    assert ids[0] < ids[1] < ids[2]  # nested
    for subset, per_category in ((quarter, 2), (half, 4)):
        counts = {c: sum(o["category"] == c for o in subset) for c in ("bowl", "mug", "can")}
        assert set(counts.values()) == {per_category}  # stratified
    assert [o["id"] for o in quarter] == sorted(ids[0], key=[o["id"] for o in objects].index)
    assert fraction_subset(objects, 0.25, data_seed=0) == quarter  # fixed by the data seed
    assert fraction_subset(objects, 0.25, data_seed=1) != quarter
    assert len(fraction_subset(objects[:3], 0.25, 0)) == 1  # at least one per category
    with pytest.raises(ValueError, match="fraction"):
        fraction_subset(objects, 0.0, 0)


def test_collate_draws_the_contacts_of_the_unlearned_variants():
    from l2g.models.pointnet2 import farthest_point_sample_np

    rng = np.random.default_rng(2)
    views = [EX.view_example("box", v, box_view(rng), box_grasps(rng), 256, 0, 0.0035)
             for v in range(2)]  # fmt: skip
    assert EX.collate(views, TINY_TRAIN, np.random.default_rng(0), "cpu", 8)["contacts"] is None
    for variant in ("fps", "no_sample"):
        batch = EX.collate(views, TINY_TRAIN, np.random.default_rng(0), "cpu", 8, variant, 16)
        again = EX.collate(views, TINY_TRAIN, np.random.default_rng(0), "cpu", 8, variant, 16)
        contacts = batch["contacts"].numpy()
        assert contacts.shape == (2, 16) and np.array_equal(contacts, again["contacts"].numpy())
        assert all(len(set(row)) == 16 and row.max() < 256 for row in contacts)
        other = EX.collate(views, TINY_TRAIN, np.random.default_rng(1), "cpu", 8, variant, 16)
        assert not np.array_equal(contacts, other["contacts"].numpy())  # a new draw a step
    fps = EX.collate(views, TINY_TRAIN, np.random.default_rng(0), "cpu", 8, "fps", 16)["contacts"]
    start = int(fps[0, 0])  # farthest points from a random start, as the compiled FPS
    assert fps[0].tolist() == farthest_point_sample_np(views[0].cloud, 16, start).tolist()
