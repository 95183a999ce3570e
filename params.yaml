# The default profile: the whole chain on a 2-core CPU. Grouped by stage; every key is
# checked against l2g/config.py (an unknown or mistyped key is an error). Profiles in
# profiles/ override some of these keys. Lengths in metres, angles in degrees.
profile: default      # the name reports/ carry; each profile overrides it
paths:                # this profile's outputs (dvc.yaml's ${paths.*}); every other profile
  data: data          # has its own (data/profiles/<name>, reports/profiles/<name>): running
  reports: reports    # it never touches these, and its report reads only its own runs
data:                 # where the chain's two sets come from (l2g/sets.py): made by the data
  generate: [synthetic, external]  # stages (objects, render, annotate) or imported by the
  released: {}        # import stage from the authors' released layout (profiles/released.yaml)
objects:
  synthetic:          # procedural ShapeNetSem-8-like set (l2g/data/objects/procedural.py)
    categories: [bowl, bottle, mug, cylinder, cuboid, tissue_box, soda_can, toy_car]
    train: 8          # objects per category and split, split by instance
    val: 2
    test: 4           # drawn from generator ranges held out from training
    seed: 0
    density: 2.0      # kg/m^3: the GPNet simulator's mass = volume * 2000 * 0.001
  external:           # unseen meshes from pybullet_data, in stable resting poses
    count: 40         # source meshes
    max_poses: 2      # resting poses kept per mesh (each pose is one object)
    drops: 12         # random drops per mesh to find the resting poses
    drop_density: 500.0  # kg/m^3, realistic, used only to find resting poses
    density: 2.0
    seed: 0
render:
  views: 5
  width: 640
  height: 480
  fov_y_deg: 45.0
  elevation_deg: [20.0, 70.0]
  distance: [0.45, 0.6]
  noise_std: 0.0      # Gaussian depth noise along each ray
  seed: 0
annotate:
  candidates: 3000    # per object: antipodal contact pairs x pitch angles
  angles: 9           # pitch angles per pair over [0, 180] degrees
  mu: 0.5             # friction cone of the antipodal test
  max_width: 0.085
  enclosing_share: 0.5  # pairs whose second contact is where the normal line leaves the
                        # object for good (across a mug or bowl), the rest on the first
                        # opposite wall (rim pinches); identical on convex objects
  sim_mode: fast      # fast | faithful (the GPNet simulator's 1 mm closing steps)
  seed: 0
model:                # l2g/models; the paper's sizes are in profiles/paper.yaml
  points: 1024        # each view resampled to this many points (paper: the whole view, ~10^4);
  encoder:            # chosen by the budget study (README: the budget study)
    npoint_factor: 0.125 # SA centres 128/32/8/2 of 1024 points, 1/8 (paper: 1024 of ~10^4)
    width_factor: 0.5   # 64-d point / 576-d global features (paper, 1.0: 128 / 1152)
  l2g:
    m: 50             # sampled contacts; m / N = 500 / 10^4 as the paper
    nn: 10            # neighbourhood size; nn / N = 100 / 10^4 as the paper
    k: 10
    t_init: 1.0
    sigma_floor: 0.01
    neighbour_xyz: true  # coordinates beside the gathered features (l2g_net.L2GConfig; paper: false)
    variant: full     # the sampling ablation's variants are the ablation study's (studies.ablation)
  gpnet:              # GPNet's heads and sampling (l2g/models/gpnet.py)
    region_width: 64  # local-region network and heads (paper scale: 128)
    train_proposals: 1000  # per training view (authors: 4000), positive_share of them
    positive_share: 0.5    # antipodal-positive, success_share of those at a successful
    success_share: 0.5     # pair (authors: 0.5, 0.5: 1000 / 1000 / 2000)
    grasp_samples: 500     # annotated grasps per view for the grasp classifier (authors: 1000)
    grasp_positive_share: 0.5  # (authors: 0.3)
    angle_weight: 0.01
  deco:               # the +DeCo models' encoder (l2g/models/deco.py)
    width_factor: 0.5 # 64-d point / 576-d global features, as PointNet++ here (paper: 1.0)
    k_local: 8
    k_global: 24
    rank: 11
    finetune: false   # frozen after pretraining: features computed once (paper: fine-tuned)
pretrain:             # pretrain_deco (l2g/training/pretrain.py): denoise + contrast on a procedural corpus
  shapes: 1000        # full-object clouds, half outside the 8 categories (paper: ShapeNetPart)
  val_shapes: 64      # held out, for the pretext metrics
  points: 1024        # (paper: 2048; 1024 x 4 shapes: ~2.2 s a step here)
  steps: 150
  batch_size: 4       # shapes a step, 4 augmented views each for the contrast
  lr: 1.0e-3
  noise: 0.02
  seed: 0
  device: auto
train:                # l2g/training/train.py
  models: [l2g, gpnet]  # on PointNet++
  deco_models: [l2g_deco, gpnet_deco]  # on DeCo, pretrained (cpu-full adds the control,
  seeds: [0]                            # l2g_deco_scratch, an untrained DeCo: the budget)
  steps: 800          # optimiser steps, the same for every model
  batch_size: 6       # (paper: 1; cpu-full: 8) 3/4 of the cost of 8 a step (README: the budget)
  lr: 1.0e-3          # the paper's 1e-4 for ~120x fewer steps (README: deviations)
  weight_decay: 1.0e-4
  lr_halve_every: 160 # a fifth of the run (paper: every 100 of 500 epochs)
  t_lr: 0.01          # the temperature's own learning rate: sigma at its floor by ~20%
  checkpoint_every: 200
  log_every: 10
  classifier_grasps: 1000
  classifier_positive: 0.3
  visible_radius: 0.0035
  predicted_weight: 1.0     # the classifier also scores the predicted grasps (paper's L_class;
  predicted_distance: 0.01  # 0: the authors' code), positive within 10 mm and 15 degrees of
  predicted_angle_deg: 15.0 # a positive annotation (README: deviations)
  predicted_share: 0.0      # > 0: those labels reweighted to this positive share
  fraction: 1.0       # training objects per category kept (the fractions study sets it)
  data_seed: 0        # which objects a fraction keeps (nested, stratified; not the seed)
  device: auto
evaluate:             # l2g/evaluation/evaluate.py
  score_min: 0.5      # the authors' threshold; the metrics at it are reported beside
  calibrate: true     # L2G's threshold: the largest multiple of 0.05 up to 0.5 that leaves
  calibrate_max_empty: 0.1  # at most 10% of the validation views without a grasp (README:
  calibrate_step: 0.05      # the threshold); GPNet thresholds inside, before its NMS
  max_width: 0.085
  ks: [10, 30, 50, 100]
  max_distance: 0.025
  max_angle_deg: 30.0
  sim_per_view: 0     # 0: every prediction simulated
  sim_mode: fast
  record_views_per_object: 1  # views of each test object in the Rerun recordings
  warmup: 3
  seed: 0
  views_per_object: 2 # the first 2 of each test object's 5 views (0: all; the budget)
  proposal_cap: 4000  # GPNet scores at most this many of a cloud's ~10^5 proposals, at
                      # random, reported in the metrics (0: all, the authors'; timing: all)
timing:               # the time-complexity study: every model on the same clouds
  clouds: 20
  warmup: 3
studies:              # the paper's Fig. 4 (l2g/studies/runs.py), on the synthetic test split
  steps: 300          # the ablation's, the M / nn runs' and their reference's budget, the
                      # fractions' floor; each annealed within its steps (README: the studies)
  ablation: [no_sample, fps, no_proj]
  models: [l2g, l2g_deco]   # swept over m and nn (the profile's own values: the reference)
  m: [25, 100]        # half and twice the profile's m and nn
  nn: [5, 20]
  fraction_models: [l2g, gpnet, l2g_deco, gpnet_deco]
  fractions: [0.25, 0.5]    # fraction x train.steps steps, at least studies.steps; 1: the main runs
  data_seed: 0
budget:               # the budget study (l2g-exp budget, l2g/studies/budget.py; outside the default chain):
  seconds: 240.0      # training seconds per run, about a main run's here (README: the budget study)
  evals: 4            # validation points per run, evenly spaced
  probe_steps: 8      # steps timed (their median) after as many warm-up steps, to size a run
  views_per_object: 2 # the first 2 views of each validation object
  models: [l2g, gpnet, l2g_deco, gpnet_deco]
  settings:           # what each setting changes (points also scales m and nn)
    default: {}
    small: {points: 512, npoint_factor: 0.0625}  # half the points, SA centres still 1/8
    large: {points: 2048, npoint_factor: 0.25}   # twice (the default before the study)
    wide: {width_factor: 1.0}                    # the paper's encoder widths
    batch12: {batch_size: 12}                    # fewer, larger steps
workers:              # where the per-object work and the evaluation's simulation run
  backend: local      # local: this machine's processes | ray: $RAY_ADDRESS's cluster, else a
                      # local Ray; the same results, so no stage lists it (README: past one machine)
