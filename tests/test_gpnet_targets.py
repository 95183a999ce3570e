"""GPNet's training labels as the authors' code makes them, on hand-made views where the right
answer is known: contact assignment (tools/proposal.py:196-283), the pair table, proposal
labels (331-371), the sampling strata (571-624) and the loss (train.py:223-236, loss.py)."""

from __future__ import annotations

import numpy as np
import torch

from l2g.models import gpnet as G
from l2g.models import gpnet_proposals as GP
from l2g.models import gpnet_targets as GT

D = torch.float64
R = GP.CELL_RADIUS


def test_each_grasp_goes_to_the_point_nearest_its_nearer_contact() -> None:
    cloud = torch.tensor(
        [[0.0, 0.0, 0.0], [0.002, 0.0, 0.0], [0.05, 0.0, 0.0], [0.1, 0.0, 0.0]], dtype=D
    )
    # entries: (first contact, the grasp it is); grasp 0 in both orders, its first contact
    # 0.5 mm from point 0 (and 1.5 mm from point 1, also within 3.5 mm), its second 3 mm
    # from point 2; grasp 1 only 3 mm from point 2 in its first order, 1 mm from point 3 in
    # its second; grasp 2 4 mm from every point
    c1 = torch.tensor(
        [
            [0.0005, 0.0, 0.0],
            [0.053, 0.0, 0.0],
            [0.047, 0.0, 0.0],
            [0.101, 0.0, 0.0],
            [0.0, 0.004, 0.0],
        ],
        dtype=D,
    )
    candidate = torch.tensor([0, 0, 1, 1, 2])
    entries, points = GP.assign_contacts(cloud, c1, candidate, visible=0.0035)
    # one point per grasp, the nearest (not every point within 3.5 mm); the order whose
    # contact lies nearer its point; grasp 2 nowhere
    assert entries.tolist() == [0, 3] and points.tolist() == [0, 3]
    # within 3.5 mm of the nearest point, or not
    edge = torch.tensor([[0.0, 0.0034, 0.0], [0.0, 0.0036, 0.0]], dtype=D)
    entries, points = GP.assign_contacts(cloud, edge, torch.tensor([0, 1]), visible=0.0035)
    assert entries.tolist() == [0] and points.tolist() == [0]


def test_pair_table_groups_pitches_and_keeps_the_successful_cosines() -> None:
    a, b = torch.tensor([0.03, 0.0, 0.05], dtype=D), torch.tensor([-0.03, 0.0, 0.05], dtype=D)
    c = torch.tensor([0.0, 0.03, 0.05], dtype=D)
    # pair (a, b): three pitches, two successful; pair (c, b): one failed pitch
    c1 = torch.stack([a, a, c, a])
    c2 = torch.stack([b, b, b, b])
    cos = torch.tensor([0.1, 0.2, 0.3, 0.4], dtype=D)
    label = torch.tensor([True, False, False, True])
    table = GP.pair_table(torch.tensor([7, 7, 9, 7]), c1, c2, cos, label, max_angles=3)
    assert len(table) == 2
    row = {int(p): i for i, p in enumerate(table.point)}
    ab, cb = row[7], row[9]
    torch.testing.assert_close(table.centre[ab], 0.5 * (a + b))
    assert table.success.tolist()[ab] and not table.success[cb]
    assert table.cos[ab][table.cos_mask[ab]].tolist() == [0.1, 0.4]  # annotation order
    assert not table.cos_mask[cb].any()


def view_of_three_pairs() -> tuple[torch.Tensor, GP.PairTable]:
    """Contact points 0, 1, 2 of a cloud. Point 0: a successful pair centred at (0, 0, 0.055)
    with pitches 0.2 and -0.5 and a failed pair centred 30 mm off in x; point 1: a failed
    pair centred at (0.04, 0, 0.055); point 2: nothing (no annotated grasp there)."""
    cloud = torch.tensor([[0.03, 0.0, 0.055], [0.07, 0.0, 0.055], [0.0, 0.06, 0.055]], dtype=D)
    good_centre = torch.tensor([0.0, 0.0, 0.055], dtype=D)
    bad_centre = torch.tensor([0.03, 0.0, 0.055 + 0.03], dtype=D)
    other = torch.tensor([0.04, 0.0, 0.055], dtype=D)
    table = GP.PairTable(
        point=torch.tensor([0, 0, 1]),
        centre=torch.stack([good_centre, bad_centre, other]),
        success=torch.tensor([True, False, False]),
        cos=torch.tensor([[0.2, -0.5, 0.0], [0.0] * 3, [0.0] * 3], dtype=D),
        cos_mask=torch.tensor([[True, True, False], [False] * 3, [False] * 3]),
    )
    return cloud, table


def test_a_grasp_at_a_known_cell_gets_the_authors_label() -> None:
    _, table = view_of_three_pairs()
    grid = torch.as_tensor(GP.grid_centres(), dtype=D)

    def cell_at(x: float, y: float, z: float) -> int:
        gap = torch.linalg.vector_norm(grid - torch.tensor([x, y, z], dtype=D), dim=-1)
        return int(gap.argmin())

    near_good = cell_at(0.011, 0.011, 0.055)  # (0.011, 0.011, 0.055): 15.6 mm from it
    near_bad = cell_at(0.033, 0.011, 0.099)  # 19 mm from the failed centre, 48 from the good
    far = cell_at(0.077, 0.077, 0.165)
    contact = torch.tensor([0, 0, 0, 1, 2])
    cells = torch.tensor([near_good, near_bad, far, near_good, near_good])
    props = GP.Proposals(contact, cells, grid[cells])
    t = GP.proposal_targets(props, table)
    # positive: near a pair at its own contact, successful or failed; success: the former
    assert t.positive.tolist() == [True, True, False, True, False]
    assert t.success.tolist() == [True, False, False, False, False]
    torch.testing.assert_close(t.offset[0], (grid[near_good] - table.centre[0]) / R)
    torch.testing.assert_close(t.offset[1], (grid[near_bad] - table.centre[1]) / R)
    torch.testing.assert_close(t.offset[3], (grid[near_good] - table.centre[2]) / R)
    assert (t.offset[[2, 4]] == 0).all()
    assert t.cos[0][t.cos_mask[0]].tolist() == [0.2, -0.5]
    assert not t.cos_mask[1:].any()  # no pitch target where no pair succeeded


def test_the_successful_pair_wins_over_a_nearer_failed_one() -> None:
    # point 0's failed pair 10 mm from the cell, its successful one 30 mm: both within R
    cell = torch.tensor([0.0, 0.0, 0.1], dtype=D)
    table = GP.PairTable(
        point=torch.tensor([0, 0]),
        centre=torch.stack([cell + torch.tensor([0.01, 0, 0], dtype=D), cell + 0.0173]),
        success=torch.tensor([False, True]),
        cos=torch.zeros(2, 2, dtype=D),
        cos_mask=torch.tensor([[False, False], [True, False]]),
    )
    props = GP.Proposals(torch.tensor([0]), torch.tensor([0]), cell[None])
    t = GP.proposal_targets(props, table)
    assert t.positive.item() and t.success.item()
    torch.testing.assert_close(t.offset[0], -torch.full((3,), 0.0173, dtype=D) / R)
    # strictly within the radius (the authors' <): a cell exactly R away is negative
    props = GP.Proposals(torch.tensor([1]), torch.tensor([0]), cell[None])
    edge = GP.PairTable(torch.tensor([1]), (cell + torch.tensor([R, 0, 0], dtype=D))[None],
                        torch.tensor([True]), torch.zeros(1, 2, dtype=D),
                        torch.tensor([[True, False]]))  # fmt: skip
    assert not GP.proposal_targets(props, edge).positive.item()


def test_quotas_and_strata_filled_with_repeats() -> None:
    assert GT.quotas(4000, 0.5, (10_000, 30_000)) == (2000, 2000)
    assert GT.quotas(2000, 0.5, (1500, 300)) == (1000, 1000)  # shares, not what is there
    assert GT.quotas(2000, 0.5, (0, 300)) == (0, 2000)  # an empty stratum's share moves
    assert GT.quotas(1000, 0.3, (5, 0)) == (1000, 0)
    assert GT.quotas(10, 0.5, (0, 0)) == (0, 0)
    g = torch.Generator().manual_seed(0)
    pool = torch.tensor([4, 8, 15])
    filled = GT.draw_stratum(pool, 10, g)
    assert len(filled) == 10 and filled[:3].tolist() == [4, 8, 15]  # whole, then repeats
    assert set(filled.tolist()) <= {4, 8, 15}
    some = GT.draw_stratum(torch.arange(100), 30, g)
    assert len(some) == 30 and len(set(some.tolist())) == 30  # without replacement


def test_each_step_draws_the_authors_three_strata() -> None:
    # a view of 6000 candidate proposals: 1500 positive at successful pairs, 300 at failed
    # ones, the rest negative; and 900 assigned grasps, 100 successful
    n = 6000
    success = torch.zeros(n, dtype=torch.bool)
    success[:1500] = True
    positive = success.clone()
    positive[1500:1800] = True
    cloud = torch.rand(64, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float32)
    cloud = cloud * 0.05
    contact = torch.arange(n) % 64
    grid = torch.as_tensor(GP.grid_centres(), dtype=torch.float32)
    index = positive.nonzero()[:, 0]
    view = GT.ViewCandidates(
        candidates=GP.Proposals(contact, torch.arange(n) % 1000, grid[torch.arange(n) % 1000]),
        positive=positive,
        success=success,
        positive_index=index,
        positive_targets=GP.ProposalTargets(
            positive[index],
            success[index],
            torch.zeros(len(index), 3),
            torch.zeros(len(index), GP.MAX_ANGLES),
            torch.zeros(len(index), GP.MAX_ANGLES, dtype=torch.bool),
        ),  # fmt: skip
        grasp_point=torch.arange(900) % 64,
        grasp_centre=cloud[torch.arange(900) % 64] + 0.01,
        grasp_cos=torch.zeros(900),
        grasp_label=torch.arange(900) < 100,
        regions=GP.region_candidates(cloud).int(),
    )
    cfg = GP.GPNetConfig()  # the authors': 4000 proposals, 1000 grasps at 30%
    t = GT.sample_targets(cloud, view, cfg, torch.Generator().manual_seed(0))
    assert len(t.proposals) == 4000
    assert int(t.targets.success.sum()) == 1000
    assert int((t.targets.positive & ~t.targets.success).sum()) == 1000  # 300, repeated
    assert int((~t.targets.positive).sum()) == 2000
    assert len(t.grasp_contact) == 1000 and int(t.grasp_label.sum()) == 300  # 100, repeated
    # the classifier's samples sit on their points with their own centres
    hit = t.grasp_contact
    torch.testing.assert_close(t.grasp_centre, cloud[hit] + 0.01)


def test_offset_and_angle_losses_equal_the_authors_formulas() -> None:
    # two views: view 0 three proposals (a successful positive, a failed positive, a negative),
    # view 1 one successful positive and a padded slot
    offset = torch.tensor([[[0.1, -0.2, 0.3], [0.5, 0.5, 0.5], [0.0, 0, 0]], [[0.0, 0, 0]] * 3])
    target = torch.zeros(2, 3, 3)
    target[0, 0] = torch.tensor([0.0, 0.0, 0.1])
    target[0, 1] = torch.tensor([0.9, 0.9, 0.9])  # failed: no pull on the pose head
    target[1, 0] = torch.tensor([0.2, 0.0, 0.0])
    offset[1, 0] = torch.tensor([0.0, 0.4, 0.0])
    cos = torch.tensor([[0.5, 0.0, 0.0], [-0.3, 0.0, 0.0]])
    cos_t = torch.zeros(2, 3, 2)
    cos_t[0, 0] = torch.tensor([0.1, 0.8])
    cos_t[1, 0] = torch.tensor([-0.2, 0.0])
    cos_mask = torch.zeros(2, 3, 2, dtype=torch.bool)
    cos_mask[0, 0] = True
    cos_mask[1, 0, 0] = True
    batch = GT.GPNetBatch(
        contact=torch.zeros(2, 3, dtype=torch.long), centre=torch.zeros(2, 3, 3),
        region_index=torch.zeros(2, 3, 1, dtype=torch.long),
        region_valid=torch.ones(2, 3, 1, dtype=torch.bool),
        positive=torch.tensor([[True, True, False], [True, False, False]]),
        success=torch.tensor([[True, False, False], [True, False, False]]),
        offset=target, cos=cos_t, cos_mask=cos_mask,
        proposal_mask=torch.tensor([[True, True, True], [True, False, False]]),
        grasp_contact=torch.zeros(2, 1, dtype=torch.long), grasp_centre=torch.zeros(2, 1, 3),
        grasp_index=torch.zeros(2, 1, 1, dtype=torch.long),
        grasp_valid=torch.ones(2, 1, 1, dtype=torch.bool), grasp_cos=torch.zeros(2, 1),
        grasp_label=torch.ones(2, 1), grasp_mask=torch.ones(2, 1, dtype=torch.bool),
    )  # fmt: skip
    out = {
        "antipodal_logits": torch.zeros(2, 3),
        "offset": offset,
        "cos": cos,
        "grasp_logits": torch.zeros(2, 1),
    }
    _, parts = G.gpnet_loss(out, batch, angle_weight=0.01)
    # train.py: sum(gt_score * MSE(pred, gt).sum(-1)) / sum(gt_score), gt_score 1 at the
    # two successful positives
    sq0 = 0.1**2 + 0.2**2 + 0.2**2
    sq1 = 0.2**2 + 0.4**2
    assert abs(parts["offset"].item() - (sq0 + sq1) / 2) < 1e-6
    # loss.py with epsilon 0.01: M = 2 for the first, 1 for the second
    eps = 0.01
    first = (1 - eps * 3 / 2) * (0.5 - 0.8) ** 2 + eps / 2 * ((0.5 - 0.1) ** 2 + (0.5 - 0.8) ** 2)
    second = (1 - eps * 2) * 0.1**2 + eps * 0.1**2
    assert abs(parts["angle"].item() - (first + second) / 2) < 1e-6
    assert abs(parts["antipodal"].item() - np.log(2.0)) < 1e-6  # every real proposal
    assert parts["positive_share"].item() == 3 / 4
