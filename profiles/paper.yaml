# The paper's scale (ShapeNetSem-8: 196 train / 30 test objects, ~100k grasps each;
# YCB-76: 76 objects in 259 resting poses, 10 views). Meant for a GPU machine with many
# cores for the simulator. Overrides params.yaml.
profile: paper
paths:
  data: data/profiles/paper
  reports: reports/profiles/paper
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
model:                # the authors' network on the whole view, batch 1, ~98k steps
  points: 10000
  encoder:
    npoint_factor: 1.0
    width_factor: 1.0
  l2g:
    m: 500
    nn: 100
    neighbour_xyz: false  # the authors' heads see encoder features only
  gpnet:
    region_width: 128
    train_proposals: 4000   # the authors' code: 1000 / 1000 / 2000 strata
    grasp_samples: 1000     # the authors' sample_num and --posi_ratio
    grasp_positive_share: 0.3
  deco:
    width_factor: 1.0
    finetune: true    # the paper fine-tunes the pretrained encoder
pretrain:             # the paper: ShapeNetPart (~16.9k shapes), 2048 points
  shapes: 16000
  val_shapes: 512
  points: 2048
  steps: 50000
  batch_size: 16
train:
  models: [l2g, gpnet]
  deco_models: [l2g_deco, gpnet_deco, l2g_deco_scratch]
  seeds: [0, 1, 2]
  steps: 98000
  lr: 1.0e-4         # the authors'
  batch_size: 1
  lr_halve_every: 19600
  t_lr: 1.0e-4
  checkpoint_every: 2000
  log_every: 50
  predicted_weight: 0.0  # the authors' code: the classifier learns from annotated grasps only
evaluate:
  views_per_object: 0  # every view of every test object
  proposal_cap: 0      # GPNet scores every proposal, as the authors' code
studies:
  steps: 98000         # every study run at the main runs' budget, as the paper
  m: [250, 1000]       # around the paper's 500 (its Fig. 4 sweeps M and nn)
  nn: [50, 200]        # around the paper's 100
