# A larger CPU run over several sittings (resumable stage by stage). Overrides params.yaml.
profile: cpu-full
paths:
  data: data/profiles/cpu-full
  reports: reports/profiles/cpu-full
objects:
  synthetic:
    train: 20
    val: 4
    test: 6
  external:
    count: 80
    max_poses: 3
    drops: 24
annotate:
  candidates: 3000
model:
  points: 2048          # (the default: 1024)
  encoder:
    npoint_factor: 0.5  # 512 SA centres of the 2048 points (the default: 128 of 1024)
  l2g:
    m: 100              # m / N and nn / N as the default's and the paper's
    nn: 20
train:
  models: [l2g, gpnet]
  deco_models: [l2g_deco, gpnet_deco, l2g_deco_scratch]
  seeds: [0, 1, 2]
  steps: 4000
  batch_size: 8        # (the default: 6)
  lr_halve_every: 800
  t_lr: 0.0015
evaluate:
  views_per_object: 0  # every view of every test object
  proposal_cap: 0      # GPNet scores every proposal, as the authors' code
studies:
  m: [50, 200]
  nn: [10, 40]
  steps: 4000          # the ablation and sweeps at the main runs' budget (reference: their end)
