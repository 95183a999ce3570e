"""The overfitting check: GPNet and L2G trained on three views of one object until their
decoded grasps on those same views succeed in simulation. A model that cannot memorise three
views has a bug (GPNet at d70f7c4, before its labels, loss and classifier followed the
authors' code: 36% on these views at the same settings)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

import l2g.training.checkpoints as CK
import l2g.training.diagnostics as DG
import l2g.training.train as T
from l2g.config import (
    Config,
    EncoderConfig,
    GPNetModelConfig,
    L2GModelConfig,
    ModelConfig,
    TrainConfig,
)
from l2g.data.annotate import annotate_candidates
from l2g.data.dataset import DataSet, model_cloud, read_npz, view_points, view_rng
from l2g.data.objects.build import write_object
from l2g.data.objects.procedural import generate
from l2g.data.render import Intrinsics, render_views
from l2g.data.sim.trial import GraspSimulator
from l2g.evaluation.evaluate import Predictor, sim_subsample
from l2g.grasp import contacts_to_pose, ordered_to_canonical_cos
from l2g.io import write_npz
from l2g.models.gpnet import GPNet

VIEWS = 3
MODEL = ModelConfig(
    points=512,
    encoder=EncoderConfig(npoint_factor=0.25, width_factor=0.25),
    l2g=L2GModelConfig(m=24, nn=8),
    gpnet=GPNetModelConfig(region_width=64, train_proposals=400, grasp_samples=200),
)
TRAIN = TrainConfig(
    steps=100,
    batch_size=VIEWS,
    lr=1e-2,
    lr_halve_every=65,
    checkpoint_every=100,
    log_every=25,
    classifier_grasps=200,
    device="cpu",
)


@pytest.fixture(scope="module")
def one_object(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """data/synthetic with one procedural cuboid, its three rendered views and 600 antipodal
    candidates labelled in the simulator, listed as the train and the val split."""
    root = tmp_path_factory.mktemp("overfit") / "data"
    ds = DataSet(root / "synthetic")
    obj = generate("cuboid", np.random.default_rng(0), "train")
    meta = write_object(ds.root, "box", obj.mesh, obj.parts, hausdorff=0.0)
    views = render_views(
        obj.mesh,
        VIEWS,
        np.random.default_rng(1),
        Intrinsics.from_fov(320, 240, 45.0),
        elevation_deg=(20.0, 70.0),
        distance=(0.45, 0.6),
    )
    write_npz(ds.views("box"), **views)
    cand = annotate_candidates(obj.mesh, 600, 9, np.random.default_rng(2), enclosing_share=0.5)
    with GraspSimulator(ds.urdf("box"), mode="fast") as sim:
        outcome = sim.run(cand["centres"], cand["quats_wxyz"])
    write_npz(ds.grasps("box"), contacts=cand["contacts"], cos=cand["cos"], success=outcome == 0)
    entry = {"id": "box", "category": "cuboid", **meta}
    ds.write_manifest({"objects": [{**entry, "split": s} for s in ("train", "val")], "skipped": []})
    return root


def decoded_success(checkpoint: Path, root: Path, share: float = 0.5, most: int = 40) -> float:
    """The mean over the training views of the simulated success of the top `share` of each
    view's decoded grasps by score: L2G's predictions, GPNet's before its NMS (which keeps a
    handful on a small box, one per 40 mm and 60 degrees), at most `most` of them evenly
    spaced in rank (`sim_subsample`). A view without a grasp is 0."""
    net, model, _ = CK.model_from_checkpoint(checkpoint, None, "cpu")
    ds = DataSet(root / "synthetic")
    views = read_npz(ds.views("box"), ("points", "offsets"))
    rates, rng = [], np.random.default_rng(0)
    with GraspSimulator(ds.urdf("box"), mode="fast") as sim:
        for v in range(VIEWS):
            points = view_points(views, v)
            if isinstance(net, GPNet):
                cloud = model_cloud(points, model.points, view_rng(0, "box", v))
                out = net.eval().predict(
                    torch.from_numpy(cloud.astype(np.float32)),
                    torch.Generator().manual_seed(v),
                    suppress=False,
                )
                contacts = torch.stack([out["c1"], out["c2"]], 1).double().numpy()
                cos = ordered_to_canonical_cos(contacts, out["cos"].double().numpy())
                centres, quats, _ = contacts_to_pose(contacts, cos)
            else:
                pred = Predictor(net, model)(points, view_rng(0, "box", v))
                centres, quats = pred.centres, pred.quaternions_wxyz
            pick = sim_subsample(max(1, round(share * len(centres))), most, rng)
            ok = sim.run(centres[pick], quats[pick]) == 0 if len(centres) else np.zeros(1)
            rates.append(float(ok.mean()))  # a view without a grasp counts 0
    return float(np.mean(rates))


@pytest.mark.parametrize("model", ["gpnet", "l2g"])
def test_memorises_three_views(one_object: Path, tmp_path: Path, model: str) -> None:
    cfg = Config(model=MODEL, train=TRAIN)
    result = T.train(cfg, model, 0, one_object, tmp_path / model, progress=False)
    rate = decoded_success(result.checkpoint, one_object)
    assert rate >= 0.8, (model, rate, result.history[-1])
    # the training diagnostics (the val split is the same object) are in the report, with
    # the memorised pose head a few millimetres off (GPNet 3.5, L2G 4.4 mm median here)
    val = result.report["val"]
    wanted = {k for k in DG.DIAGNOSTICS if "antipodal" not in k or model == "gpnet"}
    assert wanted <= set(val), sorted(wanted - set(val))
    assert val["val_offset_mm_median"] < 6.0
    assert result.report["diagnostics"][-1][0] == TRAIN.steps


def test_the_check_fails_an_untrained_model(one_object: Path, tmp_path: Path) -> None:
    cfg = Config(model=MODEL, train=dataclasses.replace(TRAIN, steps=1, checkpoint_every=1))
    result = T.train(cfg, "gpnet", 0, one_object, tmp_path / "gpnet", progress=False)
    assert decoded_success(result.checkpoint, one_object) < 0.8
