"""The two point-cloud encoders behind one interface: `PointNet2MSG` (PointNet2Config) and
`DeCoEncoder` (DeCoConfig). Both map a cloud (B, N, 3) to per-point features (B, N, point_dim)
and a global feature (B, global_dim), take an optional `indices` argument and offer
`precompute(cloud)` (PointNet++'s fixed sampling and grouping indices; nothing for DeCo, whose
neighbourhoods are in a learned feature space)."""

from __future__ import annotations

from torch import nn

from l2g.models.deco import DeCoConfig, DeCoEncoder
from l2g.models.pointnet2 import PointNet2Config, PointNet2MSG

EncoderSpec = PointNet2Config | DeCoConfig


def build_encoder(cfg: EncoderSpec) -> nn.Module:
    """The encoder a config describes."""
    if isinstance(cfg, DeCoConfig):
        return DeCoEncoder(cfg)
    if isinstance(cfg, PointNet2Config):
        return PointNet2MSG(cfg)
    raise TypeError(f"no encoder for a {type(cfg).__name__}")
