"""L2G network and its torch grasp geometry on tiny synthetic clouds, on the CPU."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from l2g.grasp import contacts_to_pose, grasp_frame
from l2g.models.geometry import (
    contacts_to_pose_torch,
    denormalise_points,
    grasp_frame_torch,
    normalise_points,
)
from l2g.models.l2g_net import GraspClassifier, L2GConfig, L2GNet, SoftProjection
from l2g.models.pointnet2 import PointNet2Config
from l2g.training.losses import l2g_loss

N, M, NN = 256, 16, 8


def random_grasps(g: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """g random contact pairs (g, 2, 3), some axis-aligned or horizontal, and cosines (g,)."""
    rng = np.random.default_rng(seed)
    contacts = rng.normal(size=(g, 2, 3))
    contacts[:50, 1] = contacts[:50, 0] + [0.05, 0.0, 0.0]  # horizontal, along x: guarded
    contacts[50:100, 1, 2] = contacts[50:100, 0, 2]  # horizontal, generic
    contacts[100:120, 1] = contacts[100:120, 0] + [0.0, 0.0, 0.03]  # vertical
    cos = rng.uniform(-1, 1, size=g)
    cos[:10] = 1.0
    cos[10:20] = 0.0
    return contacts, cos


def test_geometry_agrees_with_numpy() -> None:
    contacts, cos = random_grasps(500)
    for order in (contacts, contacts[:, ::-1]):
        t = torch.from_numpy(order.copy())
        c1, c2, tc = t[:, 0], t[:, 1], torch.from_numpy(cos)
        np.testing.assert_allclose(
            grasp_frame_torch(c1, c2, tc).numpy(), grasp_frame(contacts, cos), atol=1e-5
        )
        centre, quat, width = contacts_to_pose_torch(c1, c2, tc)
        ref = contacts_to_pose(contacts, cos)
        for ours, theirs in zip((centre, quat, width), ref, strict=True):
            np.testing.assert_allclose(ours.numpy(), theirs, atol=1e-5)


def test_geometry_batched_and_differentiable() -> None:
    contacts, cos = random_grasps(24, seed=1)
    t = torch.from_numpy(contacts).reshape(4, 6, 2, 3).requires_grad_()
    tc = torch.from_numpy(cos).reshape(4, 6)
    tc[0, 0] = 1.0
    _, quat, _ = contacts_to_pose_torch(t[..., 0, :], t[..., 1, :], tc)
    assert quat.shape == (4, 6, 4)
    quat.sum().backward()
    assert torch.isfinite(t.grad).all()


def test_normalise_round_trip() -> None:
    pts = torch.tensor([[0.11, -0.055, 0.22], [0.0, 0.0, 0.0]])
    n = normalise_points(pts)
    torch.testing.assert_close(n[0], torch.tensor([1.0, -0.5, 1.0]))
    torch.testing.assert_close(denormalise_points(n), pts)


def test_soft_projection_at_floor_and_gradient() -> None:
    grid = torch.stack(torch.meshgrid(*[torch.arange(4.0) * 0.5] * 3, indexing="ij"), -1)
    cloud = grid.reshape(1, -1, 3)
    proj = SoftProjection(k=10, t_init=0.05, sigma_floor=0.01)  # t^2 below the floor
    sampled = cloud[:, [5, 17, 40]].clone()
    projected, sigma = proj(sampled, cloud)
    assert sigma.item() == pytest.approx(0.01)
    torch.testing.assert_close(projected, sampled, atol=1e-3, rtol=0)
    proj = SoftProjection(k=10, t_init=1.0, sigma_floor=0.01)
    projected, sigma = proj(sampled + 0.1, cloud)
    projected.sum().backward()
    assert proj.t.grad is not None and proj.t.grad != 0


def test_hard_project_unique_first_occurrence() -> None:
    cloud = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]])
    sampled = torch.tensor([[[1.9, 0, 0], [0.1, 0, 0], [2.1, 0, 0], [0.0, 0, 0], [0.9, 0, 0]]])
    (idx,) = SoftProjection.hard_project(sampled, cloud)
    assert idx.tolist() == [2, 0, 1]


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="variant"):
        L2GConfig(variant="random")
    with pytest.raises(ValueError, match="nn"):
        L2GConfig(nn=0)


def tiny_net(seed: int = 0, variant: str = "full") -> L2GNet:
    """Half-width encoder (quarter width leaves whole 4-unit layers dead at some seeds)."""
    torch.manual_seed(seed)
    enc = PointNet2Config().scaled(npoint_factor=0.125, width_factor=0.5)
    return L2GNet(L2GConfig(encoder=enc, m=M, nn=NN, k=4, variant=variant))


def tiny_batch(b: int = 1, seed: int = 0) -> tuple[torch.Tensor, dict]:
    """b random clouds in a 0.3-wide cube of the normalised box (dense enough that the first
    SA layer's 0.05 balls hold several points), with sampling targets, positives and
    classifier grasps."""
    g = torch.Generator().manual_seed(seed)
    cloud = torch.rand(b, N, 3, generator=g) * 0.3 + torch.tensor([-0.15, -0.15, 0.1])
    pick = torch.randint(0, N, (b, 24), generator=g)
    rows = torch.arange(b)[:, None]
    pos_c1, pos_c2 = cloud[rows, pick[:, :12]], cloud[rows, pick[:, 12:]]
    batch = {
        "sample_targets": [cloud[i, pick[i]] for i in range(b)],
        "pos_c1": pos_c1,
        "pos_c2": pos_c2,
        "pos_cos": torch.rand(b, 12, generator=g) * 2 - 1,
        "cls_c1": pos_c1[:, :10],
        "cls_c2": pos_c2[:, :10],
        "cls_cos": torch.rand(b, 10, generator=g) * 2 - 1,
        "cls_labels": (torch.rand(b, 10, generator=g) < 0.3).float(),
    }
    return cloud, batch


def run_train(net: L2GNet, cloud: torch.Tensor, batch: dict) -> dict:
    return net.forward_train(cloud, batch["cls_c1"], batch["cls_c2"], batch["cls_cos"])


def test_classifier_is_the_aggregate_of_grasp_plus_every_neighbour() -> None:
    """The classifier adds the grasp's embedding to each of the nn neighbours' features, then
    aggregates; it computes that through the summed blocks of the aggregate's linear map.
    Same values and gradients as the direct form."""
    torch.manual_seed(0)
    cls = GraspClassifier(channels=7, nn_=5).double()
    feats = torch.randn(2, 9, 5, 7, dtype=torch.float64, requires_grad=True)
    c2, cos = torch.randn(2, 9, 3, dtype=torch.float64), torch.rand(2, 9, dtype=torch.float64)
    grasp = cls.embed(torch.cat([c2, cos[..., None]], dim=-1))
    direct = cls.head(cls.aggregate(feats + grasp[:, :, None, :]))[..., 0]
    fast = cls(feats, c2, cos)
    torch.testing.assert_close(fast, direct)
    inputs = (feats, *cls.parameters())
    for g_fast, g_direct in zip(
        torch.autograd.grad(fast.sum(), inputs, retain_graph=True),
        torch.autograd.grad(direct.sum(), inputs),
        strict=True,
    ):
        torch.testing.assert_close(g_fast, g_direct)


def test_forward_train_shapes_and_gradients() -> None:
    net = tiny_net()
    cloud, batch = tiny_batch(b=2)
    out = run_train(net, cloud, batch)
    assert out["sampled"].shape == out["projected"].shape == out["pred_c2"].shape == (2, M, 3)
    assert out["pred_cos"].shape == (2, M) and out["cls_logits"].shape == (2, 10)
    assert out["sigma"].shape == ()
    total, parts = l2g_loss(out, batch)
    assert torch.isfinite(total) and set(parts) == {"cc", "sigma", "centre", "quat", "bce"}
    total.backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or not p.grad.any()]
    assert not missing


def test_predict_unique_contacts_and_scores() -> None:
    net = tiny_net()
    cloud, _ = tiny_batch(b=2)
    preds = net.predict(cloud)
    assert len(preds) == 2
    for b, p in enumerate(preds):
        mb = p["indices"].numel()
        assert 1 <= mb <= M and len(set(p["indices"].tolist())) == mb
        torch.testing.assert_close(p["c1"], cloud[b, p["indices"]])
        assert p["c2"].shape == (mb, 3) and p["cos"].shape == (mb,)
        assert ((p["scores"] >= 0) & (p["scores"] <= 1)).all()


def test_tiny_overfit() -> None:
    net = tiny_net(seed=1)
    cloud, batch = tiny_batch(b=1, seed=1)
    indices = net.encoder.precompute(cloud)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    losses = []
    for _ in range(60):
        out = net.forward_train(
            cloud, batch["cls_c1"], batch["cls_c2"], batch["cls_cos"], indices=indices
        )
        total, _ = l2g_loss(out, batch)
        opt.zero_grad()
        total.backward()
        opt.step()
        losses.append(total.item())
    assert losses[-1] < losses[0] / 2, losses


def test_sampling_ablation_variants_forward_loss_and_predict() -> None:
    cloud, batch = tiny_batch(b=2)
    full_total, _ = l2g_loss(run_train(tiny_net(), cloud, batch), batch)
    # no_proj: the same network and outputs, the loss without its sigma term
    net = tiny_net(variant="no_proj")
    out = run_train(net, cloud, batch)
    total, parts = l2g_loss(out, batch, projection=net.uses_projection_loss)
    torch.testing.assert_close(total + parts["sigma"], full_total)
    for variant, count in (("fps", M), ("no_sample", N)):
        net = tiny_net(variant=variant)
        assert net.sampler is None and not net.learned
        contacts = net.fixed_contacts(cloud)
        assert contacts.shape == (2, count)
        with pytest.raises(ValueError, match="contacts"):
            run_train(net, cloud, batch)
        out = net.forward_train(
            cloud, batch["cls_c1"], batch["cls_c2"], batch["cls_cos"], contacts=contacts[:, :M]
        )
        assert "sampled" not in out and "sigma" not in out
        torch.testing.assert_close(
            out["projected"], cloud[torch.arange(2)[:, None], contacts[:, :M]]
        )
        total, parts = l2g_loss(out, batch, projection=net.uses_projection_loss)
        assert set(parts) == {"centre", "quat", "bce"} and torch.isfinite(total)
        total.backward()
        for b, p in enumerate(net.predict(cloud)):  # fps: M farthest points; no_sample: all
            assert p["indices"].tolist() == contacts[b].tolist()
            torch.testing.assert_close(p["c1"], cloud[b, p["indices"]])
    fps = tiny_net(variant="fps").fixed_contacts(cloud)
    assert len(set(fps[0].tolist())) == M and fps[0, 0] == 0  # distinct, from point 0


def test_the_authors_initialisation_of_encoder_and_heads() -> None:
    """Every Linear layer of the PointNet++ encoder and of the sampler, regressor and
    classifier: kaiming_normal_ weights (std sqrt(2 / fan_in)) and zero biases, as the
    authors' pytorch_utils helpers (REFERENCE.md); the point features then vary across a
    cloud at initialisation (torch's default init leaves them nearly constant)."""
    torch.manual_seed(0)
    enc = PointNet2Config().scaled(npoint_factor=0.125)  # the paper's widths, N = 256 points
    net = L2GNet(L2GConfig(encoder=enc, m=M, nn=NN, k=4))
    layers = {n: m for n, m in net.named_modules() if isinstance(m, torch.nn.Linear)}
    assert {n.split(".")[0] for n in layers} == {"encoder", "sampler", "regressor", "classifier"}
    for name, layer in layers.items():
        assert not layer.bias.any(), name
        fan_in = layer.weight.shape[1]
        if layer.weight.numel() >= 4096:  # enough weights for a 10% estimate of the spread
            std = layer.weight.std().item()
            assert std == pytest.approx((2.0 / fan_in) ** 0.5, rel=0.1), name
    assert isinstance(net.classifier.embed[-1], torch.nn.ReLU)  # the embedding's final ReLU
    cloud, _ = tiny_batch()
    with torch.no_grad():
        points, _ = net.encoder(cloud)  # (1, N, C)
    spread = points.std(dim=1).mean() / points.abs().mean()
    assert spread > 0.02, float(spread)  # torch default init: 4e-4
