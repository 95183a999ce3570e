"""The data: objects and their simulator models (objects/), the virtual depth camera
(render), antipodal candidates (annotate) labelled by the GPNet simulator's gripper and trial
in pybullet (sim/), the on-disk data set format and the clouds the models see (dataset), the
authors' released layout read and written (released), and a user's cloud files (cloud_io).
It owns everything under data/<set>/. It may import only the shared core at the top of l2g/
(config, io, grasp, workers, ...): never models, training, evaluation, tracking or report, so
that the data stages' code hash and dependencies stay their own.
"""
