# Tests: the whole chain in about 3 minutes. Overrides params.yaml. Every stage family runs,
# each as few times as covers its code: the main models of the default profile, one run per
# study (the ablation's FPS, one M, one nn, GPNet at one fraction); most of a stage's cost
# here is its process start, so stages, not sizes, set the chain's time.
profile: smoke
paths:
  data: data/profiles/smoke
  reports: reports/profiles/smoke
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
model:
  points: 512
  encoder:
    npoint_factor: 0.25
    width_factor: 0.25
  deco:
    width_factor: 0.25
    k_local: 4
    k_global: 6
  l2g:
    m: 24
    nn: 8
  gpnet:
    region_width: 16
    train_proposals: 64
    grasp_samples: 32
pretrain:
  shapes: 16
  val_shapes: 8
  points: 128
  steps: 4
  batch_size: 4
train:
  models: [l2g, gpnet]
  deco_models: [l2g_deco, gpnet_deco]  # the control's training: tests/test_train.py
  steps: 12
  batch_size: 2
  lr_halve_every: 6
  t_lr: 0.05
  checkpoint_every: 5
  log_every: 2
  classifier_grasps: 64
evaluate:
  warmup: 1
  proposal_cap: 2000
  views_per_object: 0 # every view (the default profile evaluates the first 2)
  score_min: 0.0      # a few steps of training score every grasp below 0.5; keep them all
timing:
  clouds: 4
  warmup: 1
studies:
  steps: 6
  ablation: [fps]
  models: [l2g]
  m: [12]
  nn: [4]
  fraction_models: [gpnet]
  fractions: [0.5]
budget:
  seconds: 2.0
  evals: 2
  probe_steps: 2
  views_per_object: 1
  settings:
    small: {points: 256}
