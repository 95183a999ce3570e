"""The networks in torch: the PointNet++ MSG encoder (pointnet2) and DeCo's (deco) behind one
interface (encoders), L2G (l2g_net) and GPNet (gpnet, with its grid proposals and training
targets in gpnet_proposals and gpnet_targets), and the differentiable grasp geometry they share
(geometry). It may import only the shared core at the top of l2g/ (grasp, distributed): never
data, sim, training or anything above, so a model is a function of tensors alone.
"""
