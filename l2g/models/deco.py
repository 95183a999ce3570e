"""DeCo, the denoise-and-contrast encoder (REFERENCE.md, "DeCo encoder (code)"), in pure torch.

Two branches over a cloud (B, N, 3), fused into the interface of `PointNet2MSG`: per-point
features (B, N, point_dim) and a global feature (B, global_dim), point_dim = 128 and
global_dim = 1152 at width_factor 1.

- Local branch: a point MLP 3 -> 33 -> 66 -> 99 (LeakyReLU 0.2), then two residual blocks of
  three low-rank graph convolutions (GPDNet style) over the k = 8 nearest neighbours in
  feature space, found once at each block's input.
- Global branch: DGCNN with k = 24: EdgeConv 64, 64, 128, 256 (each on the k nearest
  neighbours of its input features, the first in coordinates), concatenated to 512, a linear
  map to 1024 and a max-pool over the points.
- Fusion: the local 99-d feature mapped to 128 plus the global code mapped to 128, LeakyReLU
  0.2; global feature = max-pool of the fused point features (128) ++ the global code (1024),
  as PointNet++'s 128 ++ 1024.

No batch norm, as the PointNet++ encoder. Every width scales with `width_factor` (the CPU
profiles use 0.5, as for PointNet++).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

LEAK = 0.2
FILTER_LEAK = 0.02  # the filter-generating network's slope (GPDNet)
EDGE_SCALE = 10.0  # edge weight exp(-|e|^2 / EDGE_SCALE)


@dataclass(frozen=True)
class DeCoConfig:
    """Widths at width_factor 1 are the authors'; k_local, k_global neighbours; rank of the
    graph convolutions' filters."""

    width_factor: float = 1.0
    k_local: int = 8
    k_global: int = 24
    rank: int = 11

    def __post_init__(self) -> None:
        if self.width_factor <= 0 or min(self.k_local, self.k_global, self.rank) < 1:
            raise ValueError("DeCoConfig: width_factor > 0 and k_local, k_global, rank >= 1")

    def w(self, channels: int) -> int:
        return max(1, round(channels * self.width_factor))

    @property
    def local_widths(self) -> tuple[int, int, int]:
        return self.w(33), self.w(66), self.w(99)

    @property
    def edge_widths(self) -> tuple[int, int, int, int]:
        return self.w(64), self.w(64), self.w(128), self.w(256)

    @property
    def code_dim(self) -> int:
        return self.w(1024)

    @property
    def point_dim(self) -> int:
        return self.w(128)

    @property
    def global_dim(self) -> int:
        return self.point_dim + self.code_dim

    @property
    def filter_rank(self) -> int:
        return max(1, round(self.rank * self.width_factor))


def feature_knn(features: Tensor, k: int) -> Tensor:
    """(B, N, k) long: the k nearest points of each point in feature space (B, N, C), itself
    included (distance 0), nearest first."""
    sq = (features * features).sum(-1)
    d2 = sq[:, :, None] + sq[:, None, :] - 2.0 * features @ features.transpose(1, 2)
    return d2.topk(k, dim=-1, largest=False, sorted=True).indices


def gather_neighbours(features: Tensor, index: Tensor) -> Tensor:
    """features (B, N, C), index (B, N, k) -> (B, N, k, C)."""
    b, n, k = index.shape
    flat = index.reshape(b, n * k, 1).expand(-1, -1, features.shape[-1])
    return torch.gather(features, 1, flat).reshape(b, n, k, -1)


class LowRankGraphConv(nn.Module):
    """One graph convolution: for the edge i -> j, e = h_j - h_i drives a small network that
    emits two rank-r factors theta1, theta2 (r x C) and r scales; the message is
    theta2^T [(theta1 h_j) * scales] weighted by exp(-|e|^2 / 10), summed over the k
    neighbours; output = (W_self h_i + sum) / (k + 1) + bias, LeakyReLU 0.2."""

    def __init__(self, channels: int, rank: int) -> None:
        super().__init__()
        self.channels, self.rank = channels, rank
        self.filter_hidden = nn.Linear(channels, channels)
        self.filter_out = nn.Linear(channels, 2 * rank * channels + rank)
        self.self_map = nn.Linear(channels, channels, bias=False)
        self.bias = nn.Parameter(torch.zeros(channels))

    def forward(self, h: Tensor, index: Tensor) -> Tensor:
        b, n, k = index.shape
        c, r = self.channels, self.rank
        neighbours = gather_neighbours(h, index)  # (B, N, k, C)
        edge = neighbours - h[:, :, None]
        filters = self.filter_out(F.leaky_relu(self.filter_hidden(edge), FILTER_LEAK))
        theta1 = filters[..., : r * c].reshape(b, n, k, r, c)
        theta2 = filters[..., r * c : 2 * r * c].reshape(b, n, k, r, c)
        scales = filters[..., 2 * r * c :]  # (B, N, k, r)
        inner = torch.einsum("bnkrc,bnkc->bnkr", theta1, neighbours) * scales
        message = torch.einsum("bnkrc,bnkr->bnkc", theta2, inner)
        weight = torch.exp(-(edge * edge).sum(-1, keepdim=True) / EDGE_SCALE)
        out = (self.self_map(h) + (weight * message).sum(2)) / (k + 1) + self.bias
        return F.leaky_relu(out, LEAK)


class ResidualGraphBlock(nn.Module):
    """Three graph convolutions on one neighbour graph (found at the block's input), plus the
    input."""

    def __init__(self, channels: int, rank: int, k: int) -> None:
        super().__init__()
        self.k = k
        self.convs = nn.ModuleList(LowRankGraphConv(channels, rank) for _ in range(3))

    def forward(self, h: Tensor) -> Tensor:
        index = feature_knn(h, self.k)
        out = h
        for conv in self.convs:
            out = conv(out, index)
        return h + out


class EdgeConv(nn.Module):
    """DGCNN's EdgeConv: max over the k nearest neighbours (in the input's feature space) of
    LeakyReLU(W [h_j - h_i, h_i])."""

    def __init__(self, in_channels: int, out_channels: int, k: int) -> None:
        super().__init__()
        self.k = k
        self.linear = nn.Linear(2 * in_channels, out_channels, bias=False)

    def forward(self, h: Tensor) -> Tensor:
        neighbours = gather_neighbours(h, feature_knn(h, self.k))
        centre = h[:, :, None].expand_as(neighbours)
        edge = torch.cat([neighbours - centre, centre], dim=-1)
        return F.leaky_relu(self.linear(edge), LEAK).amax(dim=2)


class DeCoEncoder(nn.Module):
    """cloud (B, N, 3) -> point features (B, N, point_dim), global feature (B, global_dim);
    the call signature of `PointNet2MSG` (its `indices` argument is accepted and unused:
    DeCo's neighbourhoods are in feature space, learned, so nothing can be precomputed)."""

    def __init__(self, cfg: DeCoConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or DeCoConfig()
        w1, w2, w3 = cfg.local_widths
        self.point_mlp = nn.ModuleList([nn.Linear(3, w1), nn.Linear(w1, w2), nn.Linear(w2, w3)])
        self.blocks = nn.ModuleList(
            ResidualGraphBlock(w3, cfg.filter_rank, cfg.k_local) for _ in range(2)
        )
        widths = cfg.edge_widths
        ins = (3,) + widths[:-1]
        self.edge_convs = nn.ModuleList(
            EdgeConv(i, o, cfg.k_global) for i, o in zip(ins, widths, strict=True)
        )
        self.code = nn.Linear(sum(widths), cfg.code_dim)
        self.fuse_local = nn.Linear(w3, cfg.point_dim)
        self.fuse_global = nn.Linear(cfg.code_dim, cfg.point_dim)

    def local_features(self, cloud: Tensor) -> Tensor:
        """(B, N, 3) -> (B, N, 99 * width_factor), the local branch (denoising pretext)."""
        h = cloud
        for layer in self.point_mlp:
            h = F.leaky_relu(layer(h), LEAK)
        for block in self.blocks:
            h = block(h)
        return h

    def global_code(self, cloud: Tensor) -> Tensor:
        """(B, N, 3) -> (B, 1024 * width_factor), the global branch (contrastive pretext)."""
        h, parts = cloud, []
        for conv in self.edge_convs:
            h = conv(h)
            parts.append(h)
        return F.leaky_relu(self.code(torch.cat(parts, dim=-1)), LEAK).amax(dim=1)

    def forward(self, cloud: Tensor, indices: object = None) -> tuple[Tensor, Tensor]:
        local = self.local_features(cloud)
        code = self.global_code(cloud)
        points = F.leaky_relu(self.fuse_local(local) + self.fuse_global(code)[:, None], LEAK)
        return points, torch.cat([points.amax(dim=1), code], dim=-1)
