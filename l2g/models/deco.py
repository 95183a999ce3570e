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
    neighbours; output = (W_self h_i + sum) / (k + 1) + bias, LeakyReLU 0.2.

    The filters are linear in the filter network's hidden layer z, so the same sums are taken
    without forming a filter per edge: theta1 h_j = sum_h z_h (W1[h] h_j) + b1 h_j with
    W1[h] h_j computed once per point, and the weighted sum over the k messages is
    W2-contracted once per point from sum_k w_k (z_k outer a_k), a = (theta1 h_j) * scales.
    That is ~4.5x fewer multiplications than generating 2 r C filter entries per edge (tested
    against the per-edge loop)."""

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
        weight, bias = self.filter_out.weight, self.filter_out.bias  # (2rC + r, H), H = C
        w1 = weight[: r * c].reshape(r, c, -1)  # theta1[r, c] = w1[r, c] . z + b1[r, c]
        w2 = weight[r * c : 2 * r * c].reshape(r, c, -1)
        b1 = bias[: r * c].reshape(r, c)
        b2 = bias[r * c : 2 * r * c].reshape(r, c)
        ws, bs = weight[2 * r * c :], bias[2 * r * c :]
        # per point j: W1[h] h_j (H x r) and b1 h_j (r), gathered for the neighbours
        per_point = torch.cat(
            [torch.einsum("rch,bnc->bnhr", w1, h).flatten(2), h @ b1.T], dim=-1
        )  # (B, N, (H + 1) r)
        neighbours = gather_neighbours(torch.cat([h, per_point], dim=-1), index)
        h_nb, u_nb = neighbours[..., :c], neighbours[..., c:].unflatten(-1, (-1, r))
        edge = h_nb - h[:, :, None]
        z = F.leaky_relu(self.filter_hidden(edge), FILTER_LEAK)  # (B, N, k, H)
        z1 = torch.cat([z, torch.ones_like(z[..., :1])], dim=-1)  # the bias as a constant unit
        scales = z @ ws.T + bs  # (B, N, k, r)
        a = torch.einsum("bnkh,bnkhr->bnkr", z1, u_nb) * scales
        w_edge = torch.exp(-(edge * edge).sum(-1) / EDGE_SCALE)  # (B, N, k)
        wa = a * w_edge[..., None]
        summed = torch.einsum("bnkh,bnkr->bnhr", z1, wa).flatten(2)  # sum_k w_k z_k (x) a_k
        w2_full = torch.cat([w2, b2[..., None]], dim=-1)  # (r, C, H + 1)
        message = summed @ w2_full.permute(2, 0, 1).reshape(-1, c)  # (B, N, C)
        out = (self.self_map(h) + message) / (k + 1) + self.bias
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
    LeakyReLU(W [h_j - h_i, h_i]). With W = [A, B] that is LeakyReLU(max_j A h_j + (B - A) h_i)
    (LeakyReLU is increasing), so the map runs once per point, not once per edge."""

    def __init__(self, in_channels: int, out_channels: int, k: int) -> None:
        super().__init__()
        self.k = k
        self.linear = nn.Linear(2 * in_channels, out_channels, bias=False)

    def forward(self, h: Tensor) -> Tensor:
        a, b = self.linear.weight.chunk(2, dim=1)
        neighbour_max = gather_neighbours(h @ a.T, feature_knn(h, self.k)).amax(dim=2)
        return F.leaky_relu(neighbour_max + h @ (b - a).T, LEAK)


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

    def precompute(self, cloud: Tensor) -> None:
        """Nothing about a cloud is fixed for DeCo (its neighbours are in feature space)."""
        return None

    def forward(self, cloud: Tensor, indices: object = None) -> tuple[Tensor, Tensor]:
        local = self.local_features(cloud)
        code = self.global_code(cloud)
        points = F.leaky_relu(self.fuse_local(local) + self.fuse_global(code)[:, None], LEAK)
        return points, torch.cat([points.amax(dim=1), code], dim=-1)
