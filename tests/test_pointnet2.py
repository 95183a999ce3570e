"""The pure-torch PointNet++ MSG encoder: sampling and grouping ops on hand-built clouds, the
paper-size network's shapes, precomputed indices and gradients, on the CPU."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest
import torch

from l2g.models.pointnet2 import (
    PointNet2Config,
    PointNet2MSG,
    ball_query,
    farthest_point_sample,
    farthest_point_sample_np,
    gather_points,
    three_nn_interpolate,
)


def cube_with_centre() -> torch.Tensor:
    """The 8 corners of [-1, 1]^3 then its centre: (1, 9, 3)."""
    corners = torch.tensor(list(itertools.product((-1.0, 1.0), repeat=3)))
    return torch.cat([corners, torch.zeros(1, 3)])[None]


def line(n: int = 10, spacing: float = 0.25) -> torch.Tensor:
    """n points along x at exact binary spacing: (1, n, 3)."""
    pts = torch.zeros(1, n, 3)
    pts[0, :, 0] = torch.arange(n) * spacing
    return pts


@pytest.fixture(scope="module")
def cloud() -> torch.Tensor:
    """Two random clouds in the normalised L2G box: (2, 2048, 3)."""
    g = torch.Generator().manual_seed(0)
    pts = torch.rand(2, 2048, 3, generator=g)
    pts[..., :2] = pts[..., :2] * 2 - 1
    return pts


@pytest.fixture(scope="module")
def model() -> PointNet2MSG:
    torch.manual_seed(0)
    return PointNet2MSG(PointNet2Config())


def test_fps_cube_picks_opposite_corner() -> None:
    idx = farthest_point_sample(cube_with_centre(), 2)
    assert idx.tolist() == [[0, 7]]  # (-1,-1,-1) then (1,1,1)


def test_fps_start_deterministic_no_duplicates() -> None:
    pts = torch.rand(3, 200, 3, generator=torch.Generator().manual_seed(1))
    a = farthest_point_sample(pts, 50)
    assert torch.equal(a, farthest_point_sample(pts, 50))
    assert (a[:, 0] == 0).all()
    start = torch.tensor([4, 7, 9])
    assert torch.equal(farthest_point_sample(pts, 1, start)[:, 0], start)
    full = farthest_point_sample(pts, 200)
    for row in full:
        assert len(set(row.tolist())) == 200
    with pytest.raises(ValueError, match="npoint"):
        farthest_point_sample(pts, 201)


def test_fps_agrees_with_fpsample() -> None:
    pts = np.random.default_rng(0).random((1024, 3)).astype(np.float32)
    ours = farthest_point_sample(torch.from_numpy(pts)[None], 128, torch.tensor([17]))[0]
    np.testing.assert_array_equal(farthest_point_sample_np(pts, 128, start=17), ours.numpy())


def test_ball_query_counts_padding_and_strict_radius() -> None:
    pts = line()  # x = 0, 0.25, ..., 2.25
    centres = pts[:, [0, 4]]
    idx = ball_query(0.5, 4, pts, centres)  # 0.5 away is excluded: strictly within
    assert idx.tolist() == [[[0, 1, 0, 0], [3, 4, 5, 3]]]
    idx = ball_query(0.6, 8, pts, centres)
    assert idx.tolist() == [[[0, 1, 2, 0, 0, 0, 0, 0], [2, 3, 4, 5, 6, 2, 2, 2]]]
    idx = ball_query(10.0, 3, pts, centres)  # the first 3 in index order, not the nearest
    assert idx.tolist() == [[[0, 1, 2], [0, 1, 2]]]
    far = torch.tensor([[[100.0, 0.0, 0.0]]])
    assert ball_query(0.1, 2, pts, far).tolist() == [[[0, 0]]]  # none found: zeros
    tiny = ball_query(1e-6, 2, pts, pts)  # every cloud point finds itself
    assert torch.equal(tiny, torch.arange(10)[None, :, None].expand(1, 10, 2))


def test_gather_points_shapes() -> None:
    x = torch.arange(2 * 5 * 3, dtype=torch.float32).view(2, 5, 3)
    idx = torch.tensor([[[0, 4]], [[1, 1]]])
    out = gather_points(x, idx)
    assert out.shape == (2, 1, 2, 3)
    assert torch.equal(out[1, 0, 0], x[1, 1]) and torch.equal(out[0, 0, 1], x[0, 4])


def test_three_nn_interpolate_exact_at_sources() -> None:
    g = torch.Generator().manual_seed(2)
    src, feats = torch.rand(2, 40, 3, generator=g), torch.randn(2, 40, 5, generator=g)
    out = three_nn_interpolate(src, src, feats)
    torch.testing.assert_close(out, feats, atol=1e-5, rtol=1e-5)
    mid = three_nn_interpolate(torch.tensor([[[0.5, 0, 0]]]), line(3, 1.0)[:, :2], feats[:1, :2])
    torch.testing.assert_close(mid[0, 0], feats[0, :2].mean(0))  # equidistant: the mean


def test_paper_config_shapes_precompute_and_gradients(
    model: PointNet2MSG, cloud: torch.Tensor
) -> None:
    assert (model.cfg.point_dim, model.cfg.global_dim) == (128, 1152)
    point_feats, global_feat = model(cloud)
    assert point_feats.shape == (2, 2048, 128) and global_feat.shape == (2, 1152)
    assert point_feats.dtype == torch.float32
    again = model(cloud, model.precompute(cloud))
    assert torch.equal(again[0], point_feats) and torch.equal(again[1], global_feat)
    model.zero_grad()
    (point_feats.square().mean() + global_feat.square().mean()).backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_small_config() -> None:
    cfg = PointNet2Config().scaled(npoint_factor=0.25, width_factor=0.5)
    assert cfg.npoints == (256, 64, 16, 4)
    net = PointNet2MSG(cfg)
    point_feats, global_feat = net(torch.rand(1, 512, 3))
    assert point_feats.shape == (1, 512, cfg.point_dim) == (1, 512, 64)
    assert global_feat.shape == (1, cfg.global_dim) == (1, 64 + 512)
    with pytest.raises(ValueError, match="fewer than"):
        PointNet2MSG().precompute(torch.rand(1, 512, 3))
    with pytest.raises(ValueError, match="npoints"):
        PointNet2Config(npoints=(16, 64, 256, 1024))


def test_forward_time_cpu(model: PointNet2MSG, cloud: torch.Tensor) -> None:
    """Printed, not asserted: B=1, N=2048, paper config, inference mode."""
    points = cloud[:1]
    with torch.no_grad():
        indices = model.precompute(points)
        model(points, indices)  # warm-up

        def best(fn) -> float:
            times = []
            for _ in range(3):
                t0 = time.perf_counter()
                fn()
                times.append(time.perf_counter() - t0)
            return min(times) * 1e3

        full = best(lambda: model(points))
        pre = best(lambda: model.precompute(points))
        reuse = best(lambda: model(points, indices))
    print(
        f"\nPointNet2MSG B=1 N=2048 CPU ({torch.get_num_threads()} threads): forward "
        f"{full:.1f} ms, precompute {pre:.1f} ms, forward with indices {reuse:.1f} ms"
    )
