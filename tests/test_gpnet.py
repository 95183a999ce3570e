"""GPNet's grid, proposals, local regions, labels and NMS on hand-built clouds and grasps."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from l2g.grasp import contacts_to_pose, finger_swap
from l2g.models import gpnet as G

D = torch.float64


def test_grid_spans_the_22_cm_cube() -> None:
    grid = G.grid_centres()
    assert grid.shape == (1000, 3)
    np.testing.assert_allclose(grid.min(0), [-0.099, -0.099, 0.011])
    np.testing.assert_allclose(grid.max(0), [0.099, 0.099, 0.209])
    np.testing.assert_allclose(grid[1] - grid[0], [0.022, 0.0, 0.0])
    assert G.CELL_RADIUS == pytest.approx(0.022 * math.sqrt(3))


def test_cells_in_box_and_thin_axis_padding() -> None:
    grid = G.grid_centres()
    cells = G.cells_in_box(np.array([-0.03, -0.03, 0.0]), np.array([0.03, 0.03, 0.05]))
    assert len(cells) == 2 * 2 * 2  # x, y in {-0.011, 0.011}, z in {0.011, 0.033}
    assert set(np.round(grid[cells, 2], 3)) == {0.011, 0.033}
    # a 5 mm thin plate still gets one layer of cells
    thin = G.cells_in_box(np.array([-0.03, -0.03, 0.0]), np.array([0.03, 0.03, 0.005]))
    assert len(thin) == 4
    np.testing.assert_allclose(grid[thin, 2], 0.011)


def test_training_and_test_cells() -> None:
    rng = np.random.default_rng(0)
    big = G.training_cells(np.array([-0.1, -0.1, 0.0]), np.array([0.1, 0.1, 0.2]), rng)
    assert len(big) == G.TRAIN_CELLS and len(np.unique(big)) == G.TRAIN_CELLS
    small_box = (np.array([-0.03, -0.03, 0.0]), np.array([0.03, 0.03, 0.05]))
    small = G.training_cells(*small_box, rng)
    inside = G.cells_in_box(*small_box)
    assert len(small) == len(inside) + G.TRAIN_OUTSIDE
    assert set(inside) <= set(small)
    cloud = np.array([[-0.1, -0.1, 0.0], [0.1, 0.1, 0.2]])
    test = G.test_cells(cloud, np.random.default_rng(1))
    assert len(test) == G.TEST_CELLS
    np.testing.assert_array_equal(test, G.test_cells(cloud, np.random.default_rng(1)))


def test_proposals_pair_points_with_cells_closer_than_75_mm() -> None:
    cloud = torch.tensor([[0.0, 0.0, 0.011], [0.09, 0.0, 0.011]], dtype=D)
    cells = torch.arange(1000)
    props = G.make_proposals(cloud, cells)
    grid = torch.as_tensor(G.grid_centres(), dtype=D)
    dist = torch.cdist(cloud, grid)
    assert len(props) == int((dist < 0.075).sum())
    for p in range(2):
        mine = props.cell[props.contact == p]
        torch.testing.assert_close(mine, (dist[p] < 0.075).nonzero()[:, 0])
    torch.testing.assert_close(props.centre, grid[props.cell])
    capped = G.cap_proposals(props, 10, torch.Generator().manual_seed(0))
    assert len(capped) == 10
    assert len(G.cap_proposals(props, 0, torch.Generator())) == len(props)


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
    props = G.Proposals(
        contact=torch.tensor([0]),
        cell=torch.tensor([0]),
        centre=torch.tensor([[0.0, 0.0, 0.03]], dtype=D),
    )
    index, valid = G.local_regions(cloud, props, k=4)
    assert index.tolist() == [[0, 1, 2, 0]]
    assert valid.tolist() == [[True, True, True, False]]
    # the first k in cloud order when more qualify
    index, valid = G.local_regions(cloud, props, k=2)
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
    grid = torch.as_tensor(G.grid_centres(), dtype=D)
    props = G.Proposals(
        contact=torch.tensor([0, 0, 1]), cell=cells[[0, 1, 0]], centre=grid[cells[[0, 1, 0]]]
    )
    t = G.proposal_targets(cloud, props, pos_c1, pos_c2, pos_cos)
    centre = 0.5 * (c1 + c2)
    near = torch.linalg.vector_norm(grid[255] - centre).item()
    assert near <= G.CELL_RADIUS  # cell 255 is (0.011, 0.011, 0.055)
    assert t.positive.tolist() == [True, False, False]  # far cell; point without a contact
    torch.testing.assert_close(t.offset[0], (grid[255] - centre) / G.CELL_RADIUS)
    assert (t.offset[1:] == 0).all()
    assert sorted(t.cos[0][t.cos_mask[0]].tolist()) == [0.0, 0.4]
    assert not t.cos_mask[1:].any()
    # the proposal's grasp with its target offset is the annotated grasp
    g_centre, g_c2 = G.grasp_from_proposal(c1, grid[255], t.offset[0])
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
    keep = G.nms(torch.as_tensor(centres), torch.as_tensor(quats), scores)
    # the swapped copy (0.99) suppresses grasp 0 and its 10 mm neighbour 1
    assert keep.tolist() == [4, 2, 3]
    assert G.nms(torch.as_tensor(centres[:2]), torch.as_tensor(quats[:2]), scores[:2]).tolist() == [
        1
    ]
