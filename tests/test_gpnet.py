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
    """The annotated grasps of the two-face cloud as entries in both contact orders:
    candidates 0-63 the facing pairs of the even rows (successful), 64-127 skewed pairs
    (failed), 128-132 successes 2 cm off the cloud (given to no point). The +x contact of
    every pair lies 1 mm outside its face point, so each grasp goes to its -x face point."""
    g = torch.Generator().manual_seed(3)
    rows = torch.arange(0, 128, 2)
    out = torch.tensor([0.001, 0.0, 0.0])
    plus = torch.cat([cloud[rows], cloud[rows], cloud[:5] + 0.02]) + out
    minus = torch.cat([cloud[rows + 128], cloud[(rows + 5) % 128 + 128], cloud[128:133] - 0.02])
    cos = torch.rand(133, generator=g) * 2 - 1
    label = torch.cat([torch.ones(64), torch.zeros(64), torch.ones(5)]).bool()
    return {
        "c1": torch.cat([plus, minus]),
        "c2": torch.cat([minus, plus]),
        "cos": torch.cat([cos, -cos]),
        "label": torch.cat([label, label]),
        "candidate": torch.cat([torch.arange(133), torch.arange(133)]),
    }


def exact_cdist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.cdist(a, b, compute_mode="donot_use_mm_for_euclid_dist")


def view_targets(
    cfg: GP.GPNetConfig, seed: int = 0, cloud: torch.Tensor | None = None, n: int = 133
) -> GT.GPNetTargets:
    """The training draw of the two-face view with its first n annotated candidates."""
    cloud = two_faces() if cloud is None else cloud
    ann = annotations(cloud)
    keep = ann["candidate"] < n
    ann = {k: v[keep] for k, v in ann.items()}
    gen = torch.Generator().manual_seed(seed)
    return GT.training_targets(cloud, *BOX, **ann, cfg=cfg, generator=gen)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="positive_share"):
        GP.GPNetConfig(positive_share=1.5)
    with pytest.raises(ValueError, match="success_share"):
        GP.GPNetConfig(success_share=-0.1)
    with pytest.raises(ValueError, match="proposal_cap"):
        GP.GPNetConfig(proposal_cap=-1)
    with pytest.raises(ValueError, match="encoder"):
        GP.GPNetConfig(encoder="pointnet2")  # type: ignore[arg-type]
    authors = GP.GPNetConfig()
    assert (authors.train_proposals, authors.positive_share, authors.success_share) == (
        4000, 0.5, 0.5
    )  # fmt: skip
    assert (authors.grasp_samples, authors.grasp_positive_share) == (1000, 0.3)
    assert authors.proposal_cap == 0 and authors.max_width == 0.085


def test_training_targets_sample_proposals_and_grasps() -> None:
    cfg = tiny_cfg()
    cloud = two_faces()
    t = view_targets(cfg)
    p = len(t.proposals)
    assert p == cfg.train_proposals < t.n_candidates
    # 100 positive (50 at successful pairs, 50 at the skewed failed ones), 100 negative
    assert int(t.targets.positive.sum()) == 100 and int(t.targets.success.sum()) == 50
    # positives only at the points the annotated grasps went to (the -x face's), negatives
    # at every point
    x = cloud[t.proposals.contact][:, 0]
    assert (x[t.targets.positive] < 0).all() and (x[~t.targets.positive] > 0).any()
    grid = torch.as_tensor(GP.grid_centres(), dtype=torch.float32)
    torch.testing.assert_close(t.proposals.centre, grid[t.proposals.cell])
    assert (
        torch.linalg.vector_norm(cloud[t.proposals.contact] - t.proposals.centre, dim=-1) < 0.075
    ).all()
    assert t.region_index.shape == t.region_valid.shape == (p, GP.LOCAL_POINTS)
    own = (t.region_index == t.proposals.contact[:, None]) & t.region_valid
    assert own.any(1).all()  # each contact lies in its own region
    # each successful positive's target offset leads back to an annotated successful centre;
    # mirrored, its contact lands 1 mm inside the +x contact (the cloud point is 1 mm in)
    good = t.targets.success
    c = cloud[t.proposals.contact[good]]
    centre, c2 = GP.grasp_from_proposal(c, t.proposals.centre[good], t.targets.offset[good])
    ann = annotations(cloud)
    ok = ann["label"][:64]
    ann_centre = 0.5 * (ann["c1"][:64][ok] + ann["c2"][:64][ok])
    assert (exact_cdist(centre, ann_centre).amin(1) < 1e-6).all()
    torch.testing.assert_close(c2[:, 0], torch.full((len(c),), 0.021), atol=1e-6, rtol=0)
    assert (t.targets.cos_mask[good].sum(1) >= 1).all() and not t.targets.cos_mask[~good].any()
    # deterministic from the generator, different with another seed
    again = view_targets(cfg)
    assert torch.equal(again.proposals.contact, t.proposals.contact)
    assert torch.equal(again.proposals.cell, t.proposals.cell)
    other = view_targets(cfg, seed=1)
    assert not torch.equal(other.proposals.cell, t.proposals.cell)


def test_training_targets_fill_thin_strata_with_repeats() -> None:
    t = view_targets(tiny_cfg(), n=1)  # one annotated pair: a handful of positives
    assert len(t.proposals) == 200 and 0 < t.n_positive_candidates < 100
    # every positive is at the successful pair: its 100 draws repeat them
    assert int(t.targets.positive.sum()) == 100 == int(t.targets.success.sum())
    assert len(set(t.proposals.cell[t.targets.positive].tolist())) == t.n_positive_candidates


def test_grasp_samples_sit_at_their_own_centres() -> None:
    cloud = two_faces()
    ann = annotations(cloud)
    t = view_targets(tiny_cfg(grasp_samples=40, grasp_positive_share=0.3))
    s = len(t.grasp_contact)
    assert s == 40 and int(t.grasp_label.sum()) == 12
    # the contact is the point the grasp was given to (its -x contact's, at 0 mm), the
    # centre the annotated one, the cosine the one relative to that order; the off-cloud
    # successes are never drawn
    c = cloud[t.grasp_contact]
    centre = 0.5 * (ann["c1"] + ann["c2"])
    match = (exact_cdist(c, ann["c1"]) < 1e-7) & (exact_cdist(t.grasp_centre, centre) < 1e-7)
    r = match.float().argmax(1)
    assert match.any(1).all() and (ann["candidate"][r] < 128).all()
    assert (c[:, 0] < 0).all()
    torch.testing.assert_close(t.grasp_cos, ann["cos"][r])
    torch.testing.assert_close(t.grasp_label, ann["label"][r].float())
    # the region is taken along the grasp's own axis: the same as a proposal there
    index, valid = GP.local_regions(cloud, GP.Proposals(t.grasp_contact, t.grasp_contact,
                                                        t.grasp_centre))  # fmt: skip
    assert torch.equal(index, t.grasp_index) and torch.equal(valid, t.grasp_valid)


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
    assert not batch.success[1, 150:].any()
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
    added = torch.randn(2, 4, 7)
    fast = net(net.point_terms(feats, cloud), contact, centre, index, valid, added)
    b = torch.arange(2)[:, None, None]
    rel = (cloud[b, index] - contact[:, :, None]) / GP.LOCAL_DISTANCE
    cell = ((centre - contact) / GP.PROPOSAL_DISTANCE)[:, :, None].expand_as(rel)
    h = net.feature(feats[b, index]) + net.point(rel) + net.cell(cell) + added[:, :, None]
    slow = torch.relu(h).masked_fill(~valid[..., None], float("-inf")).amax(2)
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
        "antipodal_precision", "grasp_acc", "positive_share",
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


def test_the_grasp_classifier_reads_the_grasps_own_centre_and_cosine() -> None:
    cfg = tiny_cfg()
    net = tiny_net(cfg)
    cloud_n, batch = tiny_batch(cfg)
    with torch.no_grad():
        base = net.forward_train(cloud_n, batch)["grasp_logits"]
        moved = replace(batch, grasp_centre=batch.grasp_centre + 0.01)
        turned = replace(batch, grasp_cos=-batch.grasp_cos)
        assert not torch.allclose(net.forward_train(cloud_n, moved)["grasp_logits"], base)
        assert not torch.allclose(net.forward_train(cloud_n, turned)["grasp_logits"], base)
        # the proposals' heads do not see the classifier's samples
        other = net.forward_train(cloud_n, moved)
        torch.testing.assert_close(other["offset"], net.forward_train(cloud_n, batch)["offset"])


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


def confident_net(
    cfg: GP.GPNetConfig, grasp_bias: float = 5.0, offset: float = 0.0, keep_grasp: bool = False
) -> G.GPNet:
    """A net that accepts every proposal and regresses offset `offset` (each axis), cos 0:
    each grasp is its contact mirrored through its cell centre moved by -offset * radius.
    keep_grasp: the grasp classifier keeps its random weights (its bias raised by
    grasp_bias), else it scores every grasp sigmoid(grasp_bias)."""
    net = tiny_net(cfg)
    with torch.no_grad():
        net.antipodal[-1].weight.zero_()
        net.antipodal[-1].bias.fill_(5.0)
        if keep_grasp:
            net.grasp[-1].bias.add_(grasp_bias)
        else:
            net.grasp[-1].weight.zero_()
            net.grasp[-1].bias.fill_(grasp_bias)
        for head, bias in ((net.offset, math.atanh(offset)), (net.angle, 0.0)):
            head[-1].weight.zero_()
            head[-1].bias.fill_(bias)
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


def test_predict_scores_the_decoded_grasp_on_its_own_region() -> None:
    cfg = tiny_cfg()
    cloud = two_faces()
    net = confident_net(cfg, grasp_bias=1.0, offset=0.2, keep_grasp=True)
    pred = net.predict(cloud, torch.Generator().manual_seed(0))
    c1, c2, cos, scores = pred["c1"], pred["c2"], pred["cos"], pred["scores"]
    assert len(scores) > 1
    contact = exact_cdist(c1, cloud).argmin(1)
    decoded = 0.5 * (c1 + c2)  # cell centre - 0.2 * radius on each axis
    grid = torch.as_tensor(GP.grid_centres(), dtype=torch.float32)
    cell = decoded + 0.2 * GP.CELL_RADIUS
    assert (exact_cdist(cell, grid).amin(1) < 1e-6).all()
    # the scores are the classifier's of the decoded grasp (its region and centre), not of
    # the proposal's cell
    torch.testing.assert_close(net.score_grasps(cloud, contact, decoded, cos), scores)
    at_cell = net.score_grasps(cloud, contact, cell, cos)
    assert (at_cell - scores).abs().max() > 1e-4
    # and the decoded region differs from the cell's where the axis turns
    grasps = GP.Proposals(contact, contact, decoded)
    cells = GP.Proposals(contact, contact, cell)
    assert not torch.equal(GP.local_regions(cloud, grasps)[0], GP.local_regions(cloud, cells)[0])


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
