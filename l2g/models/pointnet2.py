"""A pure-torch PointNet++ multi-scale-grouping (MSG) encoder, no compiled ops.

The L2G encoder is the PointNet++ MSG segmentation backbone of Pointnet2_PyTorch
(erikwijmans), whose CUDA ops the authors compiled: four set-abstraction (SA) layers, four
feature-propagation (FP) layers back to 128-d per point, no batch norm (REFERENCE.md, "L2G
details (code)"). The functions below reproduce those ops' semantics:

- `farthest_point_sample` starts at index 0 and takes the first maximum on ties (the CUDA
  op's quirk of skipping points with |p| <= 1e-3 is not reproduced);
- `ball_query` keeps the first `nsample` points strictly within the radius in index order and
  pads with the first one found (zeros when none is found, as the op's zero-initialised
  output);
- `three_nn` weights the 3 nearest by 1 / (euclidean distance + 1e-8), normalised.

Coordinates are whatever the caller feeds: in L2G the cloud normalised to x, y in [-1, 1] and
z in [0, 1], in which the radii below are expressed. Sampling, grouping and interpolation
depend only on the cloud, never on learned weights, so `PointNet2MSG.precompute` computes them
once (e.g. on the CPU during data preparation) and `forward(points, indices)` reuses them; the
result is identical either way because `forward` without indices calls `precompute` itself.
Gradients flow to the input points through the grouped relative coordinates, not through the
(index-valued) sampling or the interpolation weights, as in the reference ops.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from itertools import pairwise

import numpy as np
import torch
from torch import Tensor, nn

_EPS = 1e-8  # the reference three_interpolate's 1 / (d + eps)


def square_distances(a: Tensor, b: Tensor) -> Tensor:
    """Squared distances (B, M, K) between a: (B, M, 3) and b: (B, K, 3), summed per coordinate
    as the reference kernels do (exact for coincident points, no (B, M, K, 3) temporary)."""
    d2 = (a[:, :, None, 0] - b[:, None, :, 0]) ** 2
    for k in range(1, a.shape[-1]):
        d2 = d2 + (a[:, :, None, k] - b[:, None, :, k]) ** 2
    return d2


def gather_points(x: Tensor, idx: Tensor) -> Tensor:
    """Rows of x: (B, N, C) picked by idx: (B, ...) long -> (B, ..., C)."""
    b, n, c = x.shape
    offset = torch.arange(b, device=x.device).view(-1, *([1] * (idx.dim() - 1))) * n
    flat = (idx + offset).reshape(-1)  # index_select: a faster backward than advanced indexing
    return x.reshape(b * n, c).index_select(0, flat).view(*idx.shape, c)


def farthest_point_sample(points: Tensor, npoint: int, start: Tensor | None = None) -> Tensor:
    """Farthest point sampling of points: (B, N, 3) -> (B, npoint) long indices.

    Deterministic: starts at `start` (B,) or index 0, then repeatedly takes the point farthest
    from those chosen (first maximum on ties). Loops over the npoint iterations, batched.
    """
    b, n, _ = points.shape
    if not 0 < npoint <= n:
        raise ValueError(f"farthest_point_sample: npoint={npoint} must be in [1, N={n}]")
    device = points.device
    batch = torch.arange(b, device=device)
    far = torch.zeros(b, dtype=torch.long, device=device) if start is None else start.to(device)
    idx = torch.empty(b, npoint, dtype=torch.long, device=device)
    dist = torch.full((b, n), float("inf"), dtype=points.dtype, device=device)
    for i in range(npoint):
        idx[:, i] = far
        d2 = ((points - points[batch, far][:, None, :]) ** 2).sum(-1)
        dist = torch.minimum(dist, d2)
        far = dist.argmax(-1)
    return idx


def farthest_point_sample_np(points: np.ndarray, npoint: int, start: int = 0) -> np.ndarray:
    """The same FPS on one cloud points: (N, 3) with the `fpsample` package (CPU data
    preparation) -> (npoint,) int64, starting at index `start`."""
    import fpsample

    pts = np.ascontiguousarray(points, dtype=np.float32)
    return np.asarray(fpsample.fps_sampling(pts, npoint, start_idx=start), dtype=np.int64)


def sample_centres(points: Tensor, npoint: int) -> Tensor:
    """FPS from index 0 of points: (B, N, 3) -> (B, npoint) long, on the points' device.

    On the CPU each cloud goes through `fpsample` (compiled, ~1 ms for 512 of 2048 points; the
    batched torch loop costs ~60 ms there); elsewhere the torch loop runs on the device. Both
    pick the same points (tested), so a model gives the same output on either path.
    """
    if points.device.type != "cpu":
        return farthest_point_sample(points, npoint)
    if not 0 < npoint <= points.shape[1]:
        raise ValueError(
            f"farthest_point_sample: npoint={npoint} must be in [1, N={points.shape[1]}]"
        )
    rows = [farthest_point_sample_np(p.detach().numpy(), npoint) for p in points]
    return torch.from_numpy(np.stack(rows))


def _ball_query_d2(d2: Tensor, radius: float, nsample: int) -> Tensor:
    """ball_query from precomputed squared distances d2: (B, S, N) -> (B, S, nsample)."""
    n = d2.shape[-1]
    order = torch.arange(n, device=d2.device)
    key = torch.where(d2 < radius * radius, order, n)
    k = min(nsample, n)
    found = key.topk(k, dim=-1, largest=False, sorted=True).values
    first = found[..., :1]
    first = torch.where(first == n, 0, first)
    found = torch.where(found == n, first, found)
    if k < nsample:
        found = torch.cat([found, first.expand(*first.shape[:-1], nsample - k)], dim=-1)
    return found


def ball_query(radius: float, nsample: int, points: Tensor, centres: Tensor) -> Tensor:
    """Indices (B, S, nsample) long of the first nsample points of points: (B, N, 3) strictly
    within `radius` of each of centres: (B, S, 3), in index order, padded with the first one
    found. A centre that is a cloud point always finds itself."""
    return _ball_query_d2(square_distances(centres, points), radius, nsample)


def three_nn(xyz_dst: Tensor, xyz_src: Tensor) -> tuple[Tensor, Tensor]:
    """The 3 nearest of xyz_src: (B, S, 3) to each of xyz_dst: (B, N, 3): indices (B, N, 3)
    long and inverse-distance weights (B, N, 3) summing to 1 (fewer than 3 when S < 3)."""
    d2 = square_distances(xyz_dst, xyz_src)
    d2, idx = d2.topk(min(3, xyz_src.shape[1]), dim=-1, largest=False)
    recip = 1.0 / (d2.clamp_min(0).sqrt() + _EPS)
    return idx, recip / recip.sum(-1, keepdim=True)


def interpolate(feats_src: Tensor, idx: Tensor, weight: Tensor) -> Tensor:
    """Weighted sum of feats_src: (B, S, C) rows idx: (B, N, k) with weight: (B, N, k) ->
    (B, N, C)."""
    return (gather_points(feats_src, idx) * weight[..., None]).sum(-2)


def three_nn_interpolate(xyz_dst: Tensor, xyz_src: Tensor, feats_src: Tensor) -> Tensor:
    """PointNet++ feature propagation: feats_src: (B, S, C) at xyz_src: (B, S, 3) interpolated
    at xyz_dst: (B, N, 3) by inverse distance of the 3 nearest -> (B, N, C)."""
    return interpolate(feats_src, *three_nn(xyz_dst, xyz_src))


def kaiming_init_(module: nn.Module) -> nn.Module:
    """The authors' initialisation (their pytorch_utils SharedMLP / FC helpers, REFERENCE.md
    "L2G details (code)"): every Linear layer of `module` gets kaiming_normal_ weights
    (fan-in, ReLU gain: std sqrt(2 / fan_in)) and zero biases, in place of torch's default
    (kaiming_uniform with a = sqrt(5), std sqrt(1 / (3 fan_in)), and uniform biases). With
    torch's default the point features hardly vary across a cloud at initialisation and
    the gradient reaching the first layers is orders of magnitude smaller."""
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            nn.init.kaiming_normal_(layer.weight, nonlinearity="relu")
            if layer.bias is not None:
                nn.init.zeros_(layer.bias)
    return module


def _shared_mlp(in_channels: int, widths: tuple[int, ...]) -> nn.Sequential:
    """Per-point Linear + ReLU layers: the reference's shared 1x1 convolutions (the same maths)
    applied channels-last, without batch norm; initialised as the reference by
    `PointNet2MSG` (`kaiming_init_`)."""
    layers: list[nn.Module] = []
    for width in widths:
        layers += [nn.Linear(in_channels, width), nn.ReLU()]
        in_channels = width
    return nn.Sequential(*layers)


class SetAbstractionMSG(nn.Module):
    """FPS centres, a ball query per radius, relative xyz ++ features through a shared MLP per
    scale, max-pool over each ball, scales concatenated."""

    def __init__(
        self,
        npoint: int,
        radii: tuple[float, ...],
        nsamples: tuple[int, ...],
        in_channels: int,
        mlps: tuple[tuple[int, ...], ...],
    ) -> None:
        super().__init__()
        if not len(radii) == len(nsamples) == len(mlps):
            raise ValueError(
                f"SetAbstractionMSG: radii {radii}, nsamples {nsamples} and mlps {mlps} "
                "need one entry per scale"
            )
        self.npoint, self.radii, self.nsamples = npoint, tuple(radii), tuple(nsamples)
        self.mlps = nn.ModuleList(_shared_mlp(in_channels + 3, tuple(m)) for m in mlps)
        self.out_channels = sum(m[-1] for m in mlps)

    def sample_and_group(self, xyz: Tensor) -> tuple[Tensor, tuple[Tensor, ...]]:
        """Centre indices (B, npoint) into xyz: (B, N, 3) and, per scale, ball indices
        (B, npoint, nsample)."""
        centre_idx = sample_centres(xyz, self.npoint)
        d2 = square_distances(gather_points(xyz, centre_idx), xyz)
        groups = tuple(
            _ball_query_d2(d2, r, k) for r, k in zip(self.radii, self.nsamples, strict=True)
        )
        return centre_idx, groups

    def forward(
        self,
        xyz: Tensor,
        feats: Tensor | None,
        centre_idx: Tensor | None = None,
        groups: tuple[Tensor, ...] | None = None,
    ) -> tuple[Tensor, Tensor]:
        """xyz: (B, N, 3), feats: (B, N, C) or None -> centres (B, npoint, 3) and their
        features (B, npoint, out_channels). Indices from `sample_and_group` may be passed."""
        if centre_idx is None or groups is None:
            centre_idx, groups = self.sample_and_group(xyz)
        new_xyz = gather_points(xyz, centre_idx)
        pooled = []
        for mlp, group in zip(self.mlps, groups, strict=True):
            grouped = gather_points(xyz, group) - new_xyz[:, :, None, :]
            if feats is not None:
                grouped = torch.cat([grouped, gather_points(feats, group)], dim=-1)
            pooled.append(mlp(grouped).amax(dim=2))
        return new_xyz, torch.cat(pooled, dim=-1)


class FeaturePropagation(nn.Module):
    """Coarse features interpolated at the finer points, concatenated with the finer level's
    own (skip) features, through a shared MLP."""

    def __init__(self, in_channels: int, mlp: tuple[int, ...]) -> None:
        super().__init__()
        self.mlp = _shared_mlp(in_channels, tuple(mlp))
        self.out_channels = mlp[-1]

    def forward(
        self,
        xyz_dst: Tensor,
        xyz_src: Tensor,
        feats_dst: Tensor | None,
        feats_src: Tensor,
        nn_idx: Tensor | None = None,
        nn_weight: Tensor | None = None,
    ) -> Tensor:
        """xyz_dst: (B, N, 3), xyz_src: (B, S, 3), feats_dst: (B, N, C1) or None, feats_src:
        (B, S, C2) -> (B, N, out_channels); in_channels = C1 + C2. `three_nn` output may be
        passed as nn_idx, nn_weight."""
        if nn_idx is None or nn_weight is None:
            nn_idx, nn_weight = three_nn(xyz_dst, xyz_src)
        x = interpolate(feats_src, nn_idx, nn_weight)
        if feats_dst is not None:
            x = torch.cat([x, feats_dst], dim=-1)
        return self.mlp(x)


@dataclass(frozen=True)
class PointNet2Config:
    """The L2G encoder. Defaults are the paper's (REFERENCE.md): Pointnet2_PyTorch's MSG
    segmentation backbone without batch norm.

    fp_mlps are the FP layers in the order applied, deepest first; the widths are that
    backbone's (512, 512), (512, 512), (256, 256), (128, 128), ending at 128-d per point (the
    TF original's SSG head, (256, 256), (256, 256), (256, 128), (128, 128, 128), is the
    alternative; only the last width, 128, is fixed by the paper).
    """

    npoints: tuple[int, ...] = (1024, 256, 64, 16)
    radii: tuple[tuple[float, ...], ...] = ((0.05, 0.1), (0.1, 0.2), (0.2, 0.4), (0.4, 0.8))
    nsamples: tuple[tuple[int, ...], ...] = ((16, 32),) * 4
    mlps: tuple[tuple[tuple[int, ...], ...], ...] = (
        ((16, 16, 32), (32, 32, 64)),
        ((64, 64, 128), (64, 96, 128)),
        ((128, 196, 256), (128, 196, 256)),
        ((256, 256, 512), (256, 384, 512)),
    )
    fp_mlps: tuple[tuple[int, ...], ...] = ((512, 512), (512, 512), (256, 256), (128, 128))

    def __post_init__(self) -> None:
        layers = len(self.npoints)
        for name in ("radii", "nsamples", "mlps", "fp_mlps"):
            if len(getattr(self, name)) != layers:
                raise ValueError(
                    f"PointNet2Config.{name} has {len(getattr(self, name))} entries; "
                    f"npoints has {layers} (one per SA layer)"
                )
        if any(b >= a for a, b in pairwise(self.npoints)) or self.npoints[-1] < 1:
            raise ValueError(f"PointNet2Config.npoints {self.npoints} must be decreasing, >= 1")
        for i, (r, k, m) in enumerate(zip(self.radii, self.nsamples, self.mlps, strict=True)):
            if not len(r) == len(k) == len(m):
                raise ValueError(f"PointNet2Config layer {i}: radii, nsamples, mlps per scale")
            if min(r) <= 0 or min(k) < 1 or min(min(w) for w in m) < 1:
                raise ValueError(f"PointNet2Config layer {i}: radii, nsamples, widths must be > 0")

    @property
    def sa_channels(self) -> tuple[int, ...]:
        """Output width of each SA layer (96, 256, 512, 1024 by default)."""
        return tuple(sum(m[-1] for m in scales) for scales in self.mlps)

    @property
    def point_dim(self) -> int:
        """Per-point feature width (128)."""
        return self.fp_mlps[-1][-1]

    @property
    def global_dim(self) -> int:
        """Global feature width: point_dim + last SA width (1152)."""
        return self.point_dim + self.sa_channels[-1]

    def scaled(self, npoint_factor: float = 1.0, width_factor: float = 1.0) -> PointNet2Config:
        """A smaller encoder for CPU profiles: npoints and every MLP width multiplied by the
        factors (rounded, at least 1); radii and nsamples unchanged. With width_factor < 1
        point_dim and global_dim shrink too."""

        def w(x: int) -> int:
            return max(1, round(x * width_factor))

        return replace(
            self,
            npoints=tuple(max(1, round(n * npoint_factor)) for n in self.npoints),
            mlps=tuple(tuple(tuple(w(x) for x in m) for m in s) for s in self.mlps),
            fp_mlps=tuple(tuple(w(x) for x in m) for m in self.fp_mlps),
        )


@dataclass(frozen=True)
class PointNet2Indices:
    """What `PointNet2MSG` computes from the cloud alone, per SA layer: centre indices
    (B, S_l) into the previous level and ball indices (B, S_l, nsample) per scale; per FP
    layer (deepest first): three_nn indices and weights (B, N_dst, 3)."""

    centres: tuple[Tensor, ...]
    groups: tuple[tuple[Tensor, ...], ...]
    nn_idx: tuple[Tensor, ...]
    nn_weight: tuple[Tensor, ...]

    def to(self, device: torch.device | str) -> PointNet2Indices:
        """The same indices on `device`."""
        return PointNet2Indices(
            centres=tuple(t.to(device) for t in self.centres),
            groups=tuple(tuple(t.to(device) for t in g) for g in self.groups),
            nn_idx=tuple(t.to(device) for t in self.nn_idx),
            nn_weight=tuple(t.to(device) for t in self.nn_weight),
        )


class PointNet2MSG(nn.Module):
    """points: (B, N, 3) -> per-point features (B, N, point_dim) and a global feature
    (B, global_dim) = max over points of the point features ++ max over the last SA layer."""

    def __init__(self, cfg: PointNet2Config | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or PointNet2Config()
        in_channels, self.sa = 0, nn.ModuleList()
        for npoint, radii, nsamples, mlps in zip(
            cfg.npoints, cfg.radii, cfg.nsamples, cfg.mlps, strict=True
        ):
            self.sa.append(SetAbstractionMSG(npoint, radii, nsamples, in_channels, mlps))
            in_channels = self.sa[-1].out_channels
        skips = (0, *cfg.sa_channels[:-1])[::-1]  # finer level's own width, deepest FP first
        self.fp = nn.ModuleList()
        for skip, mlp in zip(skips, cfg.fp_mlps, strict=True):
            self.fp.append(FeaturePropagation(in_channels + skip, mlp))
            in_channels = mlp[-1]
        kaiming_init_(self)

    def _levels(self, points: Tensor, centres: tuple[Tensor, ...]) -> list[Tensor]:
        """xyz of every level, the cloud first: (B, N, 3), (B, S_1, 3), ..."""
        levels = [points]
        for idx in centres:
            levels.append(gather_points(levels[-1], idx))
        return levels

    @torch.no_grad()
    def precompute(self, points: Tensor) -> PointNet2Indices:
        """Sampling, grouping and interpolation indices for points: (B, N, 3)."""
        if points.shape[1] < self.cfg.npoints[0]:
            raise ValueError(
                f"PointNet2MSG: the cloud has {points.shape[1]} points, fewer than the first "
                f"SA layer's npoint {self.cfg.npoints[0]}; resample the cloud or use "
                "PointNet2Config.scaled(npoint_factor=...)"
            )
        centres, groups, xyz = [], [], points
        for sa in self.sa:
            centre_idx, group = sa.sample_and_group(xyz)
            centres.append(centre_idx)
            groups.append(group)
            xyz = gather_points(xyz, centre_idx)
        levels = self._levels(points, tuple(centres))
        nn_pairs = [three_nn(levels[i - 1], levels[i]) for i in range(len(levels) - 1, 0, -1)]
        return PointNet2Indices(
            centres=tuple(centres),
            groups=tuple(groups),
            nn_idx=tuple(p[0] for p in nn_pairs),
            nn_weight=tuple(p[1] for p in nn_pairs),
        )

    def forward(
        self, points: Tensor, indices: PointNet2Indices | None = None
    ) -> tuple[Tensor, Tensor]:
        """points: (B, N, 3) float32 -> (B, N, point_dim), (B, global_dim). `indices` from
        `precompute(points)` skip the sampling and grouping; the result is the same."""
        if indices is None:
            indices = self.precompute(points)
        levels = self._levels(points, indices.centres)
        feats: list[Tensor | None] = [None]
        for sa, xyz, centre_idx, group in zip(
            self.sa, levels[:-1], indices.centres, indices.groups, strict=True
        ):
            feats.append(sa(xyz, feats[-1], centre_idx, group)[1])
        x = feats[-1]
        depth = len(self.sa)
        for j, fp in enumerate(self.fp):
            dst = depth - 1 - j
            x = fp(
                levels[dst],
                levels[dst + 1],
                feats[dst],
                x,
                indices.nn_idx[j],
                indices.nn_weight[j],
            )
        global_feature = torch.cat([x.amax(dim=1), feats[-1].amax(dim=1)], dim=-1)
        return x, global_feature
