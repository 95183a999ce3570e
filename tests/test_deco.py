"""DeCo encoder: output shapes and the PointNet++ interface, feature-space neighbours, the
low-rank graph convolution against a per-edge loop, gradients."""

from __future__ import annotations

import math

import pytest
import torch

from l2g.models.deco import (
    DeCoConfig,
    DeCoEncoder,
    EdgeConv,
    LowRankGraphConv,
    feature_knn,
    gather_neighbours,
)


def test_interface_dimensions_match_pointnet2() -> None:
    full = DeCoConfig()
    assert (full.point_dim, full.global_dim) == (128, 1152)
    assert full.local_widths == (33, 66, 99) and full.edge_widths == (64, 64, 128, 256)
    half = DeCoConfig(width_factor=0.5)
    assert (half.point_dim, half.global_dim) == (64, 576)  # as PointNet++ at width 0.5
    with pytest.raises(ValueError):
        DeCoConfig(k_local=0)


def test_forward_shapes_and_gradients() -> None:
    torch.manual_seed(0)
    cfg = DeCoConfig(width_factor=0.25, k_local=4, k_global=6)
    enc = DeCoEncoder(cfg)
    cloud = torch.rand(2, 64, 3)
    points, glob = enc(cloud)
    assert points.shape == (2, 64, cfg.point_dim) and glob.shape == (2, cfg.global_dim)
    assert enc.local_features(cloud).shape == (2, 64, cfg.local_widths[-1])
    assert enc.global_code(cloud).shape == (2, cfg.code_dim)
    (points.square().mean() + glob.square().mean()).backward()
    for name, p in enc.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
    # the global code does not depend on the order of the points
    perm = torch.randperm(64)
    torch.testing.assert_close(enc.global_code(cloud[:, perm]), enc.global_code(cloud))


def test_feature_knn_is_in_feature_space() -> None:
    # points close in coordinates, far in features: neighbours follow the features
    feats = torch.tensor([[[0.0, 0.0], [10.0, 0.0], [0.1, 0.0], [10.1, 0.0]]])
    index = feature_knn(feats, 2)
    assert index[0].tolist() == [[0, 2], [1, 3], [2, 0], [3, 1]]
    gathered = gather_neighbours(feats, index)
    torch.testing.assert_close(gathered[0, 1, 1], feats[0, 3])


def test_low_rank_graph_conv_matches_a_per_edge_loop() -> None:
    torch.manual_seed(1)
    conv = LowRankGraphConv(channels=5, rank=2).double()
    h = torch.randn(1, 6, 5, dtype=torch.float64)
    index = feature_knn(h, 3)
    out = conv(h, index)
    c, r, k = 5, 2, 3
    for i in range(6):
        total = conv.self_map(h[0, i])
        for j in index[0, i].tolist():
            e = h[0, j] - h[0, i]
            f = conv.filter_out(torch.nn.functional.leaky_relu(conv.filter_hidden(e), 0.02))
            theta1 = f[: r * c].reshape(r, c)
            theta2 = f[r * c : 2 * r * c].reshape(r, c)
            scales = f[2 * r * c :]
            message = theta2.T @ ((theta1 @ h[0, j]) * scales)
            total = total + math.exp(-(e @ e).item() / 10.0) * message
        expected = torch.nn.functional.leaky_relu(total / (k + 1) + conv.bias, 0.2)
        torch.testing.assert_close(out[0, i], expected)


def test_edge_conv_matches_the_per_edge_form() -> None:
    torch.manual_seed(2)
    conv = EdgeConv(4, 6, k=3).double()
    h = torch.randn(2, 7, 4, dtype=torch.float64)
    neighbours = gather_neighbours(h, feature_knn(h, 3))
    centre = h[:, :, None].expand_as(neighbours)
    naive = torch.nn.functional.leaky_relu(
        conv.linear(torch.cat([neighbours - centre, centre], dim=-1)), 0.2
    ).amax(dim=2)
    torch.testing.assert_close(conv(h), naive)
