"""GPNet's grid, proposals, local regions, labels and NMS on hand-built clouds and grasps."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from l2g.grasp import contacts_to_pose, finger_swap
from l2g.models import gpnet as G
from l2g.models import gpnet_proposals as GP
from l2g.models import gpnet_targets as GT
from l2g.models.geometry import (
    contacts_to_pose_torch,
    normalise_points,
    ordered_to_canonical_cos_torch,
    symmetric_quat_dots,
)
from l2g.models.pointnet2 import PointNet2Config

D = torch.float64


def test_grid_spans_the_22_cm_cube() -> None:
    grid = GP.grid_centres()
    assert grid.shape == (1000, 3)
    np.testing.assert_allclose(grid.min(0), [-0.099, -0.099, 0.011])
    np.testing.assert_allclose(grid.max(0), [0.099, 0.099, 0.209])
    np.testing.assert_allclose(grid[1] - grid[0], [0.022, 0.0, 0.0])
    assert GP.CELL_RADIUS == pytest.approx(0.022 * math.sqrt(3))


def test_cells_in_box_and_thin_axis_padding() -> None:
    grid = GP.grid_centres()
    cells = GP.cells_in_box(np.array([-0.03, -0.03, 0.0]), np.array([0.03, 0.03, 0.05]))
    assert len(cells) == 2 * 2 * 2  # x, y in {-0.011, 0.011}, z in {0.011, 0.033}
    assert set(np.round(grid[cells, 2], 3)) == {0.011, 0.033}
    # a 5 mm thin plate still gets one layer of cells
    thin = GP.cells_in_box(np.array([-0.03, -0.03, 0.0]), np.array([0.03, 0.03, 0.005]))
    assert len(thin) == 4
    np.testing.assert_allclose(grid[thin, 2], 0.011)


def test_training_and_test_cells() -> None:
    rng = np.random.default_rng(0)
    big = GP.training_cells(np.array([-0.1, -0.1, 0.0]), np.array([0.1, 0.1, 0.2]), rng)
    assert len(big) == GP.TRAIN_CELLS and len(np.unique(big)) == GP.TRAIN_CELLS
    small_box = (np.array([-0.03, -0.03, 0.0]), np.array([0.03, 0.03, 0.05]))
    small = GP.training_cells(*small_box, rng)
    inside = GP.cells_in_box(*small_box)
    assert len(small) == len(inside) + GP.TRAIN_OUTSIDE
    assert set(inside) <= set(small)
    cloud = np.array([[-0.1, -0.1, 0.0], [0.1, 0.1, 0.2]])
    test = GP.test_cells(cloud, np.random.default_rng(1))
    assert len(test) == GP.TEST_CELLS
    np.testing.assert_array_equal(test, GP.test_cells(cloud, np.random.default_rng(1)))


def test_proposals_pair_points_with_cells_closer_than_75_mm() -> None:
    cloud = torch.tensor([[0.0, 0.0, 0.011], [0.09, 0.0, 0.011]], dtype=D)
    cells = torch.arange(1000)
    props = GP.make_proposals(cloud, cells)
    grid = torch.as_tensor(GP.grid_centres(), dtype=D)
    dist = torch.cdist(cloud, grid)
    assert len(props) == int((dist < 0.075).sum())
    for p in range(2):
        mine = props.cell[props.contact == p]
        torch.testing.assert_close(mine, (dist[p] < 0.075).nonzero()[:, 0])
    torch.testing.assert_close(props.centre, grid[props.cell])
    capped = GP.cap_proposals(props, 10, torch.Generator().manual_seed(0))
    assert len(capped) == 10
    assert len(GP.cap_proposals(props, 0, torch.Generator())) == len(props)


def test_local_region_weights_distance_by_direction() -> None:
    # contact at the origin, cell 30 mm above it: the approach axis c - g points down (z)
    cloud = torch.tensor(
        [
            [0.0, 0.0, 0.0],  # the contact
            [0.009, 0.0, 0.0],  # perpendicular, 9 mm: 9 * (1 + 0) < 11, in
            [0.0, 0.0, 0.005],  # along the axis, 5 mm: 5 * 2 = 10 < 11, in
            [0.0, 0.0, 0.006],  # along the axis, 6 mm: 12 > 11, out
            [0.0, 0.012, 0.0],  # perpendicular, 12 mm: out
        ],
        dtype=D,
    )
    props = GP.Proposals(
        contact=torch.tensor([0]),
        cell=torch.tensor([0]),
        centre=torch.tensor([[0.0, 0.0, 0.03]], dtype=D),
    )
    index, valid = GP.local_regions(cloud, props, k=4)
    assert index.tolist() == [[0, 1, 2, 0]]
    assert valid.tolist() == [[True, True, True, False]]
    # the first k in cloud order when more qualify
    index, valid = GP.local_regions(cloud, props, k=2)
    assert index.tolist() == [[0, 1]] and valid.all()


def test_proposal_labels_offsets_and_pitches() -> None:
    # one contact pair 60 mm wide along x, centre at 50 mm height; two positive pitches
    c1 = torch.tensor([0.03, 0.0, 0.05], dtype=D)
    c2 = torch.tensor([-0.03, 0.0, 0.05], dtype=D)
    pos_c1 = torch.stack([c1, c1, c2, c2])  # both contact orders
    pos_c2 = torch.stack([c2, c2, c1, c1])
    pos_cos = torch.tensor([0.0, 0.4, -0.0, -0.4], dtype=D)
    cloud = torch.stack(
        [c1 + torch.tensor([0.001, 0.0, 0.0], dtype=D), torch.tensor([0.0, 0.05, 0.1], dtype=D)]
    )
    cells = torch.tensor([255, 999])
    grid = torch.as_tensor(GP.grid_centres(), dtype=D)
    props = GP.Proposals(
        contact=torch.tensor([0, 0, 1]), cell=cells[[0, 1, 0]], centre=grid[cells[[0, 1, 0]]]
    )
    t = GP.proposal_targets(cloud, props, pos_c1, pos_c2, pos_cos)
    centre = 0.5 * (c1 + c2)
    near = torch.linalg.vector_norm(grid[255] - centre).item()
    assert near <= GP.CELL_RADIUS  # cell 255 is (0.011, 0.011, 0.055)
    assert t.positive.tolist() == [True, False, False]  # far cell; point without a contact
    torch.testing.assert_close(t.offset[0], (grid[255] - centre) / GP.CELL_RADIUS)
    assert (t.offset[1:] == 0).all()
    assert sorted(t.cos[0][t.cos_mask[0]].tolist()) == [0.0, 0.4]
    assert not t.cos_mask[1:].any()
    # the proposal's grasp with its target offset is the annotated grasp
    g_centre, g_c2 = GP.grasp_from_proposal(c1, grid[255], t.offset[0])
    torch.testing.assert_close(g_centre, centre)
    torch.testing.assert_close(g_c2, c2)


def test_nms_distance_angle_and_finger_swap() -> None:
    contacts = np.array(
        [
            [[0.03, 0.0, 0.05], [-0.03, 0.0, 0.05]],
            [[0.03, 0.01, 0.05], [-0.03, 0.01, 0.05]],  # 10 mm away, same rotation
            [[0.0, 0.03, 0.05], [0.0, -0.03, 0.05]],  # same centre, turned 90 degrees
            [[0.03, 0.06, 0.05], [-0.03, 0.06, 0.05]],  # 60 mm away
        ]
    )
    centres, quats, _ = contacts_to_pose(contacts, np.zeros(4))
    centres = np.concatenate([centres, centres[:1]])
    quats = np.concatenate([quats, finger_swap(quats[:1])])  # the first, fingers swapped
    scores = torch.tensor([0.9, 0.95, 0.8, 0.7, 0.99])
    keep = GP.nms(torch.as_tensor(centres), torch.as_tensor(quats), scores)
    # the swapped copy (0.99) suppresses grasp 0 and its 10 mm neighbour 1
    assert keep.tolist() == [4, 2, 3]
    assert GP.nms(
        torch.as_tensor(centres[:2]), torch.as_tensor(quats[:2]), scores[:2]
    ).tolist() == [1]


def test_blocked_nms_is_exact_greedy() -> None:
    g = torch.Generator().manual_seed(0)
    c1 = torch.rand(300, 3, generator=g, dtype=D) * 0.1
    c2 = c1 + (torch.rand(300, 3, generator=g, dtype=D) - 0.5) * 0.08
    cos = torch.rand(300, generator=g, dtype=D) * 2 - 1
    centres, quats, _ = contacts_to_pose_torch(c1, c2, cos)
    scores = torch.rand(300, generator=g, dtype=D)
    whole = GP.nms(centres, quats, scores, block=10_000)
    assert 1 < len(whole) < 300
    for block in (1, 7, 64):
        assert GP.nms(centres, quats, scores, block=block).tolist() == whole.tolist()


# ---- the network, its targets, loss and inference --------------------------------------------

TINY_ENCODER = PointNet2Config().scaled(npoint_factor=0.125, width_factor=0.5)  # N >= 128


def tiny_cfg(**kw: object) -> GP.GPNetConfig:
    base = dict(encoder=TINY_ENCODER, region_width=16, train_proposals=200, grasp_samples=40)
    return GP.GPNetConfig(**{**base, **kw})


def two_faces() -> torch.Tensor:
    """(256, 3) float32 m: two 4 x 4 cm faces at x = +-2 cm, 16 x 8 points each (y fastest),
    z in [1, 5] cm; point i of the +x face (i < 128) faces point i + 128."""
    y, z = torch.meshgrid(
        torch.linspace(-0.02, 0.02, 16), torch.linspace(0.01, 0.05, 8), indexing="xy"
    )
    face = torch.stack([torch.zeros(128), y.reshape(-1), z.reshape(-1)], dim=-1)
    plus, minus = face.clone(), face.clone()
    plus[:, 0], minus[:, 0] = 0.02, -0.02
    return torch.cat([plus, minus])


BOX = (np.array([-0.02, -0.02, 0.0]), np.array([0.02, 0.02, 0.05]))


def annotations(cloud: torch.Tensor) -> dict[str, torch.Tensor]:
    """Positives: the 64 facing pairs of the even rows (two pitches for pair 0); classifier
    grasps: those 64 (success), 64 skewed pairs (failure) and 5 successes whose first contact
    is 2 cm off the cloud (not visible)."""
    g = torch.Generator().manual_seed(3)
    rows = torch.arange(0, 128, 2)
    pos_c1 = torch.cat([cloud[rows], cloud[:1]])
    pos_c2 = torch.cat([cloud[rows + 128], cloud[128:129]])
    pos_cos = torch.rand(65, generator=g) * 2 - 1
    skew = (rows + 5) % 128 + 128
    far = cloud[:5] + torch.tensor([0.02, 0.0, 0.0])
    return {
        "pos_c1": pos_c1,
        "pos_c2": pos_c2,
        "pos_cos": pos_cos,
        "grasp_c1": torch.cat([cloud[rows], cloud[rows], far]),
        "grasp_c2": torch.cat([cloud[rows + 128], cloud[skew], cloud[128:133]]),
        "grasp_cos": torch.rand(133, generator=g) * 2 - 1,
        "grasp_label": torch.cat([torch.ones(64), torch.zeros(64), torch.ones(5)]),
    }


def exact_cdist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.cdist(a, b, compute_mode="donot_use_mm_for_euclid_dist")


def view_targets(
    cfg: GP.GPNetConfig, seed: int = 0, cloud: torch.Tensor | None = None, n_pos: int = 65
) -> GT.GPNetTargets:
    cloud = two_faces() if cloud is None else cloud
    ann = annotations(cloud)
    for k in ("pos_c1", "pos_c2", "pos_cos"):
        ann[k] = ann[k][:n_pos]
    gen = torch.Generator().manual_seed(seed)
    return GT.training_targets(cloud, *BOX, **ann, cfg=cfg, generator=gen)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="positive_share"):
        GP.GPNetConfig(positive_share=1.5)
    with pytest.raises(ValueError, match="proposal_cap"):
        GP.GPNetConfig(proposal_cap=-1)
    with pytest.raises(ValueError, match="encoder"):
        GP.GPNetConfig(encoder="pointnet2")  # type: ignore[arg-type]
    assert GP.GPNetConfig().train_proposals == 4000 and GP.GPNetConfig().max_width == 0.085


def test_training_targets_sample_proposals_and_grasps() -> None:
    cfg = tiny_cfg()
    cloud = two_faces()
    t = view_targets(cfg)
    p = len(t.proposals)
    assert p == cfg.train_proposals < t.n_candidates
    assert 100 <= t.n_positive_candidates  # enough positives for half of the 200
    assert int(t.targets.positive.sum()) == 100
    # the sampled proposals are real (point, cell) pairs closer than 75 mm, with regions
    grid = torch.as_tensor(GP.grid_centres(), dtype=torch.float32)
    torch.testing.assert_close(t.proposals.centre, grid[t.proposals.cell])
    assert (
        torch.linalg.vector_norm(cloud[t.proposals.contact] - t.proposals.centre, dim=-1) < 0.075
    ).all()
    assert t.region_index.shape == t.region_valid.shape == (p, GP.LOCAL_POINTS)
    own = (t.region_index == t.proposals.contact[:, None]) & t.region_valid
    assert own.any(1).all()  # each contact lies in its own region
    # each positive's target offset leads back to an annotated grasp at its contact (either
    # contact order: both faces hold positive contacts)
    pos = t.targets.positive
    c = cloud[t.proposals.contact[pos]]
    centre, c2 = GP.grasp_from_proposal(c, t.proposals.centre[pos], t.targets.offset[pos])
    assert (c[:, 0] > 0).any() and (c[:, 0] < 0).any()
    torch.testing.assert_close(c2[:, 0], -c[:, 0])
    ann = annotations(cloud)
    ann_centre = 0.5 * (ann["pos_c1"] + ann["pos_c2"])
    assert (exact_cdist(centre, ann_centre).amin(1) < 1e-6).all()
    torch.testing.assert_close(centre[:, 0], torch.zeros(len(c)), atol=1e-6, rtol=0)
    assert (t.targets.cos_mask[pos].sum(1) >= 1).all() and not t.targets.cos_mask[~pos].any()
    # deterministic from the generator, different with another seed
    again = view_targets(cfg)
    assert torch.equal(again.proposals.contact, t.proposals.contact)
    assert torch.equal(again.proposals.cell, t.proposals.cell)
    other = view_targets(cfg, seed=1)
    assert not torch.equal(other.proposals.cell, t.proposals.cell)


def test_training_targets_rest_negative_when_positives_are_few() -> None:
    t = view_targets(tiny_cfg(), n_pos=1)  # one annotated pair: a handful of positives
    assert len(t.proposals) == 200 and 0 < t.n_positive_candidates < 100
    assert int(t.targets.positive.sum()) == t.n_positive_candidates
    every = view_targets(tiny_cfg(train_proposals=10_000))  # more than there are
    assert len(every.proposals) == every.n_candidates


def test_grasp_samples_map_to_nearest_point_and_cell() -> None:
    cloud = two_faces()
    ann = annotations(cloud)
    t = view_targets(tiny_cfg(grasp_samples=40))
    s = len(t.grasp)
    assert s == 40 and int(t.grasp_label.sum()) == 20  # half successful
    # the five invisible successes are never sampled: every contact is a cloud point at 0 mm
    # of an annotated first contact, and the cell the grid cell nearest the grasp centre
    c = cloud[t.grasp.contact]
    match = exact_cdist(c, ann["grasp_c1"]) < 1e-7  # (S, R)
    assert match.any(1).all() and not match[:, 128:].any()
    grid = torch.as_tensor(GP.grid_centres(), dtype=torch.float32)
    centre = t.grasp.centre - t.grasp_offset * GP.CELL_RADIUS
    assert (torch.linalg.vector_norm(t.grasp_offset, dim=-1) <= 0.5 + 1e-6).all()
    torch.testing.assert_close(exact_cdist(centre, grid).argmin(1), t.grasp.cell)
    # the recovered centre is the annotated one, with the annotated cosine and label
    ann_centre = 0.5 * (ann["grasp_c1"] + ann["grasp_c2"])
    r = (exact_cdist(centre, ann_centre) + exact_cdist(c, ann["grasp_c1"])).argmin(1)
    torch.testing.assert_close(cloud[t.grasp.contact], ann["grasp_c1"][r])
    torch.testing.assert_close(t.grasp_cos, ann["grasp_cos"][r])
    torch.testing.assert_close(t.grasp_label, ann["grasp_label"][r])
    assert t.grasp_index.shape == (s, GP.LOCAL_POINTS)


def tiny_batch(cfg: GP.GPNetConfig) -> tuple[torch.Tensor, GT.GPNetBatch]:
    """Two views of the two-face cloud (the second shifted 5 mm in y, fewer proposals)."""
    cloud = two_faces()
    shifted = cloud + torch.tensor([0.0, 0.005, 0.0])
    views = [view_targets(cfg), view_targets(replace(cfg, train_proposals=150), 1, shifted)]
    batch = GT.collate_targets(views)
    return normalise_points(torch.stack([cloud, shifted])), batch


def tiny_net(cfg: GP.GPNetConfig, seed: int = 0) -> G.GPNet:
    torch.manual_seed(seed)
    return G.GPNet(cfg)


def test_collate_pads_with_masks() -> None:
    cfg = tiny_cfg()
    _, batch = tiny_batch(cfg)
    width = int(batch.region_valid.sum(-1).max())  # cut to the widest real region
    assert batch.contact.shape == (2, 200) and batch.region_index.shape == (2, 200, width)
    assert 1 <= width < GP.LOCAL_POINTS and batch.region_valid[..., -1].any()
    assert batch.proposal_mask.sum(1).tolist() == [200, 150]
    assert not batch.positive[1, 150:].any() and not batch.region_valid[1, 150:].any()
    assert batch.grasp_mask.sum(1).tolist() == [40, 40] and batch.cos.shape == (2, 200, 9)


def test_region_network_equals_the_direct_point_network() -> None:
    torch.manual_seed(0)
    net = G.RegionNetwork(point_dim=5, width=7)
    cloud = torch.rand(2, 30, 3) * 0.02
    feats = torch.randn(2, 30, 5)
    index = torch.randint(0, 30, (2, 4, 6))
    valid = torch.rand(2, 4, 6) < 0.6
    valid[..., 0] = True
    contact = cloud[:, :4]
    centre = contact + 0.03
    fast = net(net.point_terms(feats, cloud), contact, centre, index, valid)
    b = torch.arange(2)[:, None, None]
    rel = (cloud[b, index] - contact[:, :, None]) / GP.LOCAL_DISTANCE
    cell = ((centre - contact) / GP.PROPOSAL_DISTANCE)[:, :, None].expand_as(rel)
    h = torch.relu(net.feature(feats[b, index]) + net.point(rel) + net.cell(cell))
    slow = h.masked_fill(~valid[..., None], float("-inf")).amax(2)
    torch.testing.assert_close(fast, slow)
    # small chunks give the same maxima
    terms = net.point_terms(feats, cloud)
    torch.testing.assert_close(
        G.region_max(terms, index, valid, max_elements=1), G.region_max(terms, index, valid)
    )


def test_forward_train_loss_shapes_and_encoded_path() -> None:
    cfg = tiny_cfg()
    net = tiny_net(cfg)
    cloud_n, batch = tiny_batch(cfg)
    out = net.forward_train(cloud_n, batch)
    assert out["antipodal_logits"].shape == out["cos"].shape == (2, 200)
    assert out["offset"].shape == (2, 200, 3) and out["grasp_logits"].shape == (2, 40)
    assert (out["offset"].abs() <= 1).all() and (out["cos"].abs() <= 1).all()
    total, parts = G.gpnet_loss(out, batch, cfg.angle_weight)
    assert torch.isfinite(total)
    assert set(parts) == {
        "antipodal", "grasp", "angle", "offset", "antipodal_acc", "antipodal_recall",
        "grasp_acc", "positive_share",
    }  # fmt: skip
    assert all(not v.requires_grad for v in parts.values())
    total.backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or not p.grad.any()]
    assert not missing
    # a precomputed (frozen) encoding gives the same outputs
    with torch.no_grad():
        encoded = net.encoder(cloud_n)
        again = net.forward_train(cloud_n, batch, encoded=encoded)
        plain = net.forward_train(cloud_n, batch)
    for k in plain:
        torch.testing.assert_close(again[k], plain[k])


def test_a_few_steps_lower_the_loss() -> None:
    cfg = tiny_cfg()
    net = tiny_net(cfg, seed=1)
    cloud_n, batch = tiny_batch(cfg)
    indices = net.encoder.precompute(cloud_n)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(100):
        total, parts = G.gpnet_loss(net.forward_train(cloud_n, batch, indices), batch)
        opt.zero_grad()
        total.backward()
        opt.step()
        losses.append(total.item())
    assert losses[-1] < 0.9 * losses[0], losses
    assert parts["antipodal_acc"] > 0.7


def confident_net(cfg: GP.GPNetConfig, grasp_bias: float = 5.0) -> G.GPNet:
    """A net that accepts every proposal and regresses offset 0, cos 0: each grasp is its
    contact mirrored through its cell centre."""
    net = tiny_net(cfg)
    with torch.no_grad():
        for head, bias in ((net.antipodal, 5.0), (net.grasp, grasp_bias)):
            head[-1].weight.zero_()
            head[-1].bias.fill_(bias)
        net.pose[-1].weight.zero_()
        net.pose[-1].bias.zero_()
    return net


def test_predict_sorted_filtered_nms_and_mirrored() -> None:
    cfg = tiny_cfg()
    cloud = two_faces()
    net = confident_net(cfg)
    pred = net.predict(cloud, torch.Generator().manual_seed(0))
    c1, c2, cos, scores = pred["c1"], pred["c2"], pred["cos"], pred["scores"]
    g = len(scores)
    assert g > 1 and pred["n_capped"] == 0 and pred["n_scored"] == pred["n_proposals"] > g
    assert (scores[:-1] >= scores[1:]).all() and (scores >= cfg.score_min).all()
    assert c1.shape == c2.shape == (g, 3) and cos.shape == (g,)
    # first contacts are cloud points; the second is the first mirrored through a cell centre
    assert (exact_cdist(c1, cloud).amin(1) == 0).all()
    grid = torch.as_tensor(GP.grid_centres(), dtype=torch.float32)
    assert (exact_cdist(0.5 * (c1 + c2), grid).amin(1) < 1e-6).all()  # float32 mid-points
    assert (torch.linalg.vector_norm(c2 - c1, dim=-1) < cfg.max_width).all()
    assert (0.5 * (c1 + c2))[:, 2].gt(0).all()
    # no two kept grasps are within both NMS thresholds
    centre, quat, _ = contacts_to_pose_torch(c1, c2, ordered_to_canonical_cos_torch(c1, c2, cos))
    angle = 2 * torch.acos(symmetric_quat_dots(quat, quat).clamp(max=1.0))
    close = (exact_cdist(centre, centre) <= cfg.nms_distance) & (angle <= cfg.nms_angle)
    assert close.sum() == g  # the diagonal only
    # deterministic given the generator
    again = net.predict(cloud, torch.Generator().manual_seed(0))
    torch.testing.assert_close(again["c1"], c1)


def test_predict_cap_and_score_filter() -> None:
    cfg = tiny_cfg()
    cloud = two_faces()
    net = confident_net(cfg)
    pred = net.predict(cloud, torch.Generator().manual_seed(0), cap=50)
    assert pred["n_scored"] == 50 and pred["n_capped"] == pred["n_proposals"] - 50 > 0
    capped = confident_net(tiny_cfg(proposal_cap=30)).predict(cloud, torch.Generator())
    assert capped["n_scored"] == 30
    rejected = confident_net(cfg, grasp_bias=-5.0).predict(cloud, torch.Generator())
    assert len(rejected["scores"]) == 0 and rejected["c1"].shape == (0, 3)
