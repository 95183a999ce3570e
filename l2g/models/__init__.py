"""The networks in torch: the PointNet++ MSG encoder (pointnet2) and DeCo's (deco) behind one
interface (encoders), L2G (l2g_net) and GPNet (gpnet, with its grid proposals and training
targets in gpnet_proposals and gpnet_targets), and the differentiable grasp geometry they share
(geometry). It may import only the shared core at the top of l2g/ (grasp, distributed): never
data, sim, training or anything above, so a model is a function of tensors alone.
"""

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
