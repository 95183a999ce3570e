# A larger CPU run over several sittings (resumable stage by stage). Overrides params.yaml.
profile: cpu-full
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
train:
  models: [l2g, gpnet]
  deco_models: [l2g_deco, l2g_deco_scratch, gpnet_deco]
  seeds: [0, 1, 2]
  steps: 4000
  lr_halve_every: 800
  t_lr: 0.0015
