"""Learned models: the PointNet++ MSG encoder shared by L2G and GPNet, the L2G network and its
differentiable grasp geometry; the DeCo encoder (`l2g.models.deco`) and GPNet's proposal
geometry (`l2g.models.gpnet`), not yet trained by the pipeline."""

from l2g.models.geometry import (
    NORMALISE,
    contacts_to_pose_torch,
    denormalise_points,
    grasp_frame_torch,
    matrix_to_quat_wxyz_torch,
    normalise_points,
)
from l2g.models.l2g_net import (
    ContactSampler,
    GraspClassifier,
    GraspRegressor,
    L2GConfig,
    L2GNet,
    SoftProjection,
    neighbourhood,
)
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
    "ContactSampler",
    "FeaturePropagation",
    "GraspClassifier",
    "GraspRegressor",
    "L2GConfig",
    "L2GNet",
    "NORMALISE",
    "PointNet2Config",
    "PointNet2Indices",
    "PointNet2MSG",
    "SetAbstractionMSG",
    "SoftProjection",
    "ball_query",
    "contacts_to_pose_torch",
    "denormalise_points",
    "farthest_point_sample",
    "farthest_point_sample_np",
    "gather_points",
    "grasp_frame_torch",
    "matrix_to_quat_wxyz_torch",
    "neighbourhood",
    "normalise_points",
    "three_nn",
    "three_nn_interpolate",
]
