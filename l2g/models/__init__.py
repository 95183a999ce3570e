"""Learned models: the PointNet++ MSG encoder shared by L2G and GPNet."""

from l2g.models.pointnet2 import (
    FeaturePropagation,
    PointNet2Config,
    PointNet2Indices,
    PointNet2MSG,
    SetAbstractionMSG,
    ball_query,
    farthest_point_sample,
    farthest_point_sample_np,
    gather_points,
    three_nn,
    three_nn_interpolate,
)

__all__ = [
    "FeaturePropagation",
    "PointNet2Config",
    "PointNet2Indices",
    "PointNet2MSG",
    "SetAbstractionMSG",
    "ball_query",
    "farthest_point_sample",
    "farthest_point_sample_np",
    "gather_points",
    "three_nn",
    "three_nn_interpolate",
]
