# The paper's scale (ShapeNetSem-8: 196 train / 30 test objects, ~100k grasps each;
# YCB-76: 76 objects in 259 resting poses, 10 views). Meant for a GPU machine with many
# cores for the simulator. Overrides params.yaml.
profile: paper
objects:
  synthetic:
    train: 25
    val: 3
    test: 4
  external:
    count: 76
    max_poses: 4
    drops: 32
render:
  views: 10
annotate:
  candidates: 100000
