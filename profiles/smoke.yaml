# Tests: the whole chain in seconds. Overrides params.yaml.
profile: smoke
objects:
  synthetic:
    categories: [bottle, mug, cuboid]
    train: 1
    val: 1
    test: 1
  external:
    count: 2
    max_poses: 1
    drops: 4
render:
  views: 2
  width: 160
  height: 120
annotate:
  candidates: 90
