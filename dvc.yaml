# The pipeline. Each stage is a thin entry point in stages/ calling l2g.pipeline; the same
# functions back `l2g-exp data ...`. Per-object outputs persist between runs and carry the
# hash of what made them, so an interrupted stage resumes and finished objects are kept.
stages:
  objects:
    foreach: ${data.generate}   # the sets made here (l2g/sets.py); the rest are imported
    do:
      cmd: python stages/objects.py ${item}
      deps:
        - stages/objects.py
        - l2g/data/objects
        - l2g/io.py
        - l2g/pipeline/common.py
        - l2g/pipeline/objects.py
        - l2g/pipeline/data.py   # the data stages' entry point (stage_main)
        - l2g/data/dataset.py
      params:
        - objects.${item}
      outs:
        - ${paths.data}/${item}/manifest.json
        - ${paths.data}/${item}/meta:
            persist: true
        - ${paths.data}/${item}/meshes:
            persist: true
        - ${paths.data}/${item}/collision:
            persist: true
        - ${paths.data}/${item}/urdf:
            persist: true
        - ${paths.reports}/data/objects-${item}.json:
            cache: false
  render:
    foreach: ${data.generate}   # the sets made here (l2g/sets.py); the rest are imported
    do:
      cmd: python stages/render.py ${item}
      deps:
        - stages/render.py
        - l2g/data/render.py
        - l2g/pipeline/common.py
        - l2g/pipeline/data.py
        - l2g/data/dataset.py
        - l2g/io.py
        - ${paths.data}/${item}/manifest.json
        - ${paths.data}/${item}/meshes
      params:
        - render
      outs:
        - ${paths.data}/${item}/views:
            persist: true
        - ${paths.reports}/data/render-${item}.json:
            cache: false
  annotate:
    foreach: ${data.generate}   # the sets made here (l2g/sets.py); the rest are imported
    do:
      cmd: python stages/annotate.py ${item}
      deps:
        - stages/annotate.py
        - l2g/data/annotate.py
        - l2g/pipeline/common.py
        - l2g/pipeline/data.py
        - l2g/grasp.py
        - l2g/data/sim
        - l2g/data/dataset.py
        - l2g/io.py
        - ${paths.data}/${item}/manifest.json
        - ${paths.data}/${item}/meshes
        - ${paths.data}/${item}/urdf
        - ${paths.data}/${item}/collision
        - ${paths.data}/${item}/views
      params:
        - annotate
      outs:
        - ${paths.data}/${item}/grasps:
            persist: true
        - ${paths.reports}/data/annotate-${item}.json:
            cache: false
  import_released:   # a set read from the authors' released layout instead of made
    foreach: ${data.released}   # role: {path, ...} (profiles/released.yaml; none by default)
    do:
      cmd: python stages/import_released.py ${key}
      deps:
        - stages/import_released.py
        - l2g/data/released.py
        - l2g/data/released_grasps.py
        - l2g/pipeline/common.py
        - l2g/pipeline/data.py
        - l2g/data/dataset.py
        - l2g/io.py
        - l2g/grasp.py
        - ${item.path}
      params:
        - data.released.${key}
      outs:
        - ${paths.data}/${key}/manifest.json
        - ${paths.data}/${key}/views
        - ${paths.data}/${key}/grasps
        - ${paths.data}/${key}/urdf
        - ${paths.data}/${key}/meshes
        - ${paths.reports}/data/objects-${key}.json:
            cache: false
  data_report:   # reads the annotate stages' reports where they exist (made with the grasps)
    cmd: python stages/data_report.py
    deps:
      - stages/data_report.py
      - l2g/pipeline/common.py
      - l2g/pipeline/data.py
      - l2g/data/dataset.py
      - l2g/io.py
      - l2g/data/render.py
      - l2g/data/sim/__init__.py
      - ${paths.data}/synthetic/grasps
      - ${paths.data}/external/grasps
      - ${paths.data}/synthetic/views
      - ${paths.data}/external/views
      - ${paths.reports}/data/objects-synthetic.json
      - ${paths.reports}/data/objects-external.json
    params:
      - profile
    outs:
      - ${paths.reports}/data.md:
          cache: false
      - ${paths.reports}/data_stats.json:
          cache: false
  pretrain_deco:
    cmd: python stages/pretrain_deco.py
    deps:
      - stages/pretrain_deco.py
      - l2g/training/pretrain.py
      - l2g/pipeline/common.py
      - l2g/pipeline/models.py
      - l2g/device.py
      - l2g/tracking/tracker.py
      - l2g/models/deco.py
      - l2g/models/geometry.py
      - l2g/data/objects/procedural.py
      - l2g/data/objects/shapes.py
      - l2g/pipeline/main.py
      - l2g/data/dataset.py
      - l2g/data/objects/collision.py
      - l2g/data/sim/__init__.py
      - l2g/grasp.py
      - l2g/io.py
      - l2g/tracking/recording.py
    params:
      - pretrain
      - model.deco
    outs:
      - ${paths.data}/pretrain/deco.pt
      - ${paths.reports}/recordings/pretrain-deco.rrd:
          cache: false
      - ${paths.reports}/pretrain/deco.json:
          cache: false
  train:
    matrix:
      model: ${train.models}
      seed: ${train.seeds}
    cmd: python stages/train.py ${item.model} ${item.seed}
    deps:
      - stages/train.py
      - l2g/training/train.py
      - l2g/training/diagnostics.py
      - l2g/pipeline/common.py
      - l2g/pipeline/models.py
      - l2g/training/examples.py
      - l2g/training/precompute.py
      - l2g/training/build.py
      - l2g/training/checkpoints.py
      - l2g/device.py
      - l2g/distributed.py
      - l2g/training/losses.py
      - l2g/models/geometry.py   # the modules the trained models run on (not every file in
      - l2g/models/pointnet2.py  # l2g/models: a model under construction does not make the
      - l2g/models/l2g_net.py    # finished runs stale; MODEL_CODE of l2g/training/train.py
                                 # is the same list)
      - l2g/models/encoders.py
      - l2g/models/gpnet.py
      - l2g/models/gpnet_proposals.py
      - l2g/models/gpnet_targets.py
      - l2g/data/dataset.py
      - l2g/grasp.py
      - l2g/data/render.py
      - l2g/tracking/tracker.py
      - l2g/tracking/recording.py
      - l2g/studies/runs.py
      - l2g/evaluation/plateau.py  # the plateau check, measured as the run trains (the evaluation's code
                        # and keys are not deps: a finished run keeps its points, l2g/evaluation/plateau.py)
      - l2g/pipeline/main.py
      - l2g/io.py
      - l2g/models/deco.py
      - ${paths.data}/synthetic/manifest.json
      - ${paths.data}/synthetic/views
      - ${paths.data}/synthetic/grasps
    params:   # named keys, not whole sections: adding a model to train.models adds its stages
      - model.points   # and leaves the finished runs alone
      - model.encoder
      - model.l2g
      - model.gpnet
      - train.steps
      - train.batch_size
      - train.lr
      - train.weight_decay
      - train.lr_halve_every
      - train.t_lr
      - train.classifier_grasps
      - train.classifier_positive
      - train.visible_radius
      - train.predicted_weight
      - train.predicted_distance
      - train.predicted_angle_deg
      - train.predicted_share
      - train.fraction
      - train.data_seed
      - train.device
      - train.checkpoint_every
      - train.log_every
    outs:
      - ${paths.data}/runs/${item.model}-${item.seed}:
          persist: true    # the checkpoint: an interrupted run resumes from it
      - ${paths.reports}/recordings/train-${item.model}-${item.seed}.rrd:
          cache: false
      - ${paths.reports}/train/${item.model}-${item.seed}.json:
          cache: false
  train_deco:    # the models on the DeCo encoder: they also depend on its code and weights
    matrix:
      model: ${train.deco_models}
      seed: ${train.seeds}
    cmd: python stages/train.py ${item.model} ${item.seed}
    deps:
      - stages/train.py
      - l2g/training/train.py
      - l2g/training/diagnostics.py
      - l2g/pipeline/common.py
      - l2g/pipeline/models.py
      - l2g/training/examples.py
      - l2g/training/precompute.py
      - l2g/training/build.py
      - l2g/training/checkpoints.py
      - l2g/device.py
      - l2g/distributed.py
      - l2g/training/losses.py
      - l2g/models/geometry.py   # the modules the trained models run on (not every file in
      - l2g/models/pointnet2.py  # l2g/models: a model under construction does not make the
      - l2g/models/l2g_net.py    # finished runs stale; MODEL_CODE of l2g/training/train.py
                                 # is the same list)
      - l2g/models/encoders.py
      - l2g/models/gpnet.py
      - l2g/models/gpnet_proposals.py
      - l2g/models/gpnet_targets.py
      - l2g/models/deco.py
      - l2g/training/pretrain.py
      - ${paths.data}/pretrain/deco.pt
      - l2g/data/dataset.py
      - l2g/grasp.py
      - l2g/data/render.py
      - l2g/tracking/tracker.py
      - l2g/tracking/recording.py
      - l2g/studies/runs.py
      - l2g/evaluation/plateau.py
      - l2g/pipeline/main.py
      - l2g/io.py
      - ${paths.data}/synthetic/manifest.json
      - ${paths.data}/synthetic/views
      - ${paths.data}/synthetic/grasps
    params:
      - model.points
      - model.encoder
      - model.l2g
      - model.gpnet
      - model.deco
      - train.steps
      - train.batch_size
      - train.lr
      - train.weight_decay
      - train.lr_halve_every
      - train.t_lr
      - train.classifier_grasps
      - train.classifier_positive
      - train.visible_radius
      - train.predicted_weight
      - train.predicted_distance
      - train.predicted_angle_deg
      - train.predicted_share
      - train.fraction
      - train.data_seed
      - train.device
      - train.checkpoint_every
      - train.log_every
    outs:
      - ${paths.data}/runs/${item.model}-${item.seed}:
          persist: true    # the checkpoint: an interrupted run resumes from it
      - ${paths.reports}/recordings/train-${item.model}-${item.seed}.rrd:
          cache: false
      - ${paths.reports}/train/${item.model}-${item.seed}.json:
          cache: false
  evaluate:
    matrix:
      model: ${train.models}
      seed: ${train.seeds}
    cmd: python stages/evaluate.py ${item.model} ${item.seed}
    deps:
      - stages/evaluate.py
      - l2g/evaluation/evaluate.py
      - l2g/tracking/recording.py
      - l2g/models/geometry.py
      - l2g/models/pointnet2.py
      - l2g/models/l2g_net.py
      - l2g/models/encoders.py
      - l2g/models/gpnet.py
      - l2g/models/gpnet_proposals.py
      - l2g/models/gpnet_targets.py
      - l2g/grasp.py
      - l2g/data/dataset.py
      - l2g/training/train.py
      - l2g/training/diagnostics.py
      - l2g/pipeline/common.py
      - l2g/pipeline/models.py
      - l2g/training/examples.py
      - l2g/training/precompute.py
      - l2g/training/build.py
      - l2g/training/checkpoints.py
      - l2g/device.py
      - l2g/distributed.py
      - l2g/data/sim
      - l2g/pipeline/main.py
      - l2g/io.py
      - l2g/data/render.py
      - l2g/studies/runs.py
      - l2g/models/deco.py
      - ${paths.data}/runs/${item.model}-${item.seed}
      - ${paths.data}/synthetic/manifest.json
      - ${paths.data}/synthetic/views
      - ${paths.data}/synthetic/grasps
      - ${paths.data}/synthetic/urdf
      - ${paths.data}/external/manifest.json
      - ${paths.data}/external/views
      - ${paths.data}/external/grasps
      - ${paths.data}/external/urdf
    params:
      - evaluate
      - train.visible_radius   # a contact's visibility in the metrics (evaluate_set)
    outs:
      - ${paths.data}/eval/${item.model}-${item.seed}
      - ${paths.reports}/recordings/${item.model}-${item.seed}-synthetic.rrd:
          cache: false
      - ${paths.reports}/recordings/${item.model}-${item.seed}-external.rrd:
          cache: false
      - ${paths.reports}/metrics/${item.model}-${item.seed}-synthetic.json:
          cache: false
      - ${paths.reports}/metrics/${item.model}-${item.seed}-external.json:
          cache: false
  evaluate_deco:
    matrix:
      model: ${train.deco_models}
      seed: ${train.seeds}
    cmd: python stages/evaluate.py ${item.model} ${item.seed}
    deps:
      - stages/evaluate.py
      - l2g/evaluation/evaluate.py
      - l2g/tracking/recording.py
      - l2g/models/geometry.py
      - l2g/models/pointnet2.py
      - l2g/models/l2g_net.py
      - l2g/models/encoders.py
      - l2g/models/gpnet.py
      - l2g/models/gpnet_proposals.py
      - l2g/models/gpnet_targets.py
      - l2g/models/deco.py
      - l2g/grasp.py
      - l2g/data/dataset.py
      - l2g/training/train.py
      - l2g/training/diagnostics.py
      - l2g/pipeline/common.py
      - l2g/pipeline/models.py
      - l2g/training/examples.py
      - l2g/training/precompute.py
      - l2g/training/build.py
      - l2g/training/checkpoints.py
      - l2g/device.py
      - l2g/distributed.py
      - l2g/data/sim
      - l2g/pipeline/main.py
      - l2g/io.py
      - l2g/data/render.py
      - l2g/studies/runs.py
      - l2g/training/pretrain.py
      - ${paths.data}/runs/${item.model}-${item.seed}
      - ${paths.data}/synthetic/manifest.json
      - ${paths.data}/synthetic/views
      - ${paths.data}/synthetic/grasps
      - ${paths.data}/synthetic/urdf
      - ${paths.data}/external/manifest.json
      - ${paths.data}/external/views
      - ${paths.data}/external/grasps
      - ${paths.data}/external/urdf
    params:
      - evaluate
      - train.visible_radius   # a contact's visibility in the metrics (evaluate_set)
    outs:
      - ${paths.data}/eval/${item.model}-${item.seed}
      - ${paths.reports}/recordings/${item.model}-${item.seed}-synthetic.rrd:
          cache: false
      - ${paths.reports}/recordings/${item.model}-${item.seed}-external.rrd:
          cache: false
      - ${paths.reports}/metrics/${item.model}-${item.seed}-synthetic.json:
          cache: false
      - ${paths.reports}/metrics/${item.model}-${item.seed}-external.json:
          cache: false
  # The studies (l2g/studies/runs.py): every run trains (data/runs/<key>-<seed>) and is evaluated
  # like the main runs on the synthetic test split; MLflow experiment = the study.
  reference:   # the ablation's and sweeps' reference: the main run's settings, studies.steps
    matrix:
      model: ${studies.models}
      seed: ${train.seeds}
    cmd: python stages/study.py ${item.model}.ref ${item.seed}
    deps: &study_deps
                       # the study stages' code and data (robustness, fractions too)
      - stages/study.py
      - l2g/studies/runs.py
      - l2g/training/train.py
      - l2g/training/diagnostics.py
      - l2g/pipeline/common.py
      - l2g/pipeline/models.py
      - l2g/pipeline/studies.py
      - l2g/training/examples.py
      - l2g/training/precompute.py
      - l2g/training/build.py
      - l2g/training/checkpoints.py
      - l2g/device.py
      - l2g/distributed.py
      - l2g/training/losses.py
      - l2g/evaluation/evaluate.py
      - l2g/models/geometry.py
      - l2g/models/pointnet2.py
      - l2g/models/l2g_net.py
      - l2g/models/encoders.py
      - l2g/models/gpnet.py
      - l2g/models/gpnet_proposals.py
      - l2g/models/gpnet_targets.py
      - l2g/models/deco.py
      - l2g/training/pretrain.py
      - ${paths.data}/pretrain/deco.pt
      - l2g/data/dataset.py
      - l2g/grasp.py
      - l2g/data/render.py
      - l2g/tracking/tracker.py
      - l2g/data/sim
      - l2g/pipeline/main.py
      - l2g/io.py
      - l2g/evaluation/plateau.py
      - l2g/tracking/recording.py
      - ${paths.data}/synthetic/manifest.json
      - ${paths.data}/synthetic/views
      - ${paths.data}/synthetic/grasps
      - ${paths.data}/synthetic/urdf
    params: &study_params
                           # a training's settings, the evaluation's and the budget
      - model.points
      - model.encoder
      - model.l2g
      - model.gpnet
      - model.deco
      - train.steps
      - train.batch_size
      - train.lr
      - train.weight_decay
      - train.lr_halve_every
      - train.t_lr
      - train.classifier_grasps
      - train.classifier_positive
      - train.visible_radius
      - train.predicted_weight
      - train.predicted_distance
      - train.predicted_angle_deg
      - train.predicted_share
      - train.fraction
      - train.data_seed
      - train.device
      - train.checkpoint_every
      - train.log_every
      - evaluate
      - studies.steps
    outs:
      - ${paths.data}/runs/${item.model}.ref-${item.seed}:
          persist: true
      - ${paths.data}/eval/${item.model}.ref-${item.seed}
      - ${paths.reports}/train/${item.model}.ref-${item.seed}.json:
          cache: false
      - ${paths.reports}/metrics/${item.model}.ref-${item.seed}-synthetic.json:
          cache: false
  ablation:    # L2G's sampler variants, studies.steps
    matrix:
      variant: ${studies.ablation}
      seed: ${train.seeds}
    cmd: python stages/study.py l2g.${item.variant} ${item.seed}
    deps: *study_deps
    params: *study_params
    outs:
      - ${paths.data}/runs/l2g.${item.variant}-${item.seed}:
          persist: true
      - ${paths.data}/eval/l2g.${item.variant}-${item.seed}
      - ${paths.reports}/train/l2g.${item.variant}-${item.seed}.json:
          cache: false
      - ${paths.reports}/metrics/l2g.${item.variant}-${item.seed}-synthetic.json:
          cache: false
  robustness_m:
    matrix:
      model: ${studies.models}
      m: ${studies.m}
      seed: ${train.seeds}
    cmd: python stages/study.py ${item.model}.m${item.m} ${item.seed}
    deps: *study_deps
    params: *study_params
    outs:
      - ${paths.data}/runs/${item.model}.m${item.m}-${item.seed}:
          persist: true
      - ${paths.data}/eval/${item.model}.m${item.m}-${item.seed}
      - ${paths.reports}/train/${item.model}.m${item.m}-${item.seed}.json:
          cache: false
      - ${paths.reports}/metrics/${item.model}.m${item.m}-${item.seed}-synthetic.json:
          cache: false
  robustness_nn:
    matrix:
      model: ${studies.models}
      nn: ${studies.nn}
      seed: ${train.seeds}
    cmd: python stages/study.py ${item.model}.nn${item.nn} ${item.seed}
    deps: *study_deps
    params: *study_params
    outs:
      - ${paths.data}/runs/${item.model}.nn${item.nn}-${item.seed}:
          persist: true
      - ${paths.data}/eval/${item.model}.nn${item.nn}-${item.seed}
      - ${paths.reports}/train/${item.model}.nn${item.nn}-${item.seed}.json:
          cache: false
      - ${paths.reports}/metrics/${item.model}.nn${item.nn}-${item.seed}-synthetic.json:
          cache: false
  fractions:   # fraction x train.steps steps (at least studies.steps) on that share of the
               # training objects
    matrix:
      model: ${studies.fraction_models}
      fraction: ${studies.fractions}
      seed: ${train.seeds}
    cmd: python stages/study.py ${item.model}.f${item.fraction} ${item.seed}
    deps: *study_deps
    params:
      - model.points
      - model.encoder
      - model.l2g
      - model.gpnet
      - model.deco
      - train.steps
      - train.batch_size
      - train.lr
      - train.weight_decay
      - train.lr_halve_every
      - train.t_lr
      - train.classifier_grasps
      - train.classifier_positive
      - train.visible_radius
      - train.predicted_weight
      - train.predicted_distance
      - train.predicted_angle_deg
      - train.predicted_share
      - train.fraction
      - train.data_seed
      - train.device
      - train.checkpoint_every
      - train.log_every
      - evaluate
      - studies.steps
      - studies.data_seed
    outs:
      - ${paths.data}/runs/${item.model}.f${item.fraction}-${item.seed}:
          persist: true
      - ${paths.data}/eval/${item.model}.f${item.fraction}-${item.seed}
      - ${paths.reports}/train/${item.model}.f${item.fraction}-${item.seed}.json:
          cache: false
      - ${paths.reports}/metrics/${item.model}.f${item.fraction}-${item.seed}-synthetic.json:
          cache: false
  timing:    # the time-complexity study: every trained model on the same clouds, one process
    cmd: python stages/timing.py
    deps:
      - stages/timing.py
      - l2g/pipeline/common.py
      - l2g/pipeline/studies.py   # the stage's code (timing_stage)
      - l2g/evaluation/evaluate.py
      - l2g/models
      - l2g/grasp.py
      - l2g/data/dataset.py
      - l2g/pipeline/main.py
      - l2g/data/render.py
      - l2g/data/sim/__init__.py
      - l2g/device.py
      - l2g/distributed.py
      - l2g/io.py
      - l2g/studies/runs.py
      - l2g/training/build.py
      - l2g/training/checkpoints.py
      - l2g/training/pretrain.py
      - ${paths.data}/runs
      - ${paths.data}/synthetic/manifest.json
      - ${paths.data}/synthetic/views
    params:
      - timing
      - evaluate.score_min
      - evaluate.max_width
      - evaluate.seed
      - train.models
      - train.deco_models
      - train.seeds
      - studies.ablation
    outs:
      - ${paths.reports}/timing.json:
          cache: false
  report:
    cmd: python stages/report.py
    deps:
      - stages/report.py
      - l2g/report/tables.py
      - l2g/report/common.py
      - l2g/report/sections.py
      - l2g/report/paper_figures.py
      - l2g/report/names.py
      - l2g/pipeline/common.py
      - l2g/pipeline/studies.py
      - ${paths.reports}/metrics
      - ${paths.reports}/train
      - ${paths.reports}/pretrain
      - ${paths.reports}/timing.json
      - l2g/report/claims.py
      - l2g/report/paper_claims.py
      - l2g/report/claims_md.py
      - l2g/report/resampling.py
      - l2g/report/evidence.py
      - l2g/report/figures.py
      - l2g/tracking/recording.py
      - l2g/studies/runs.py
      - l2g/pipeline/main.py
      - l2g/data/dataset.py
      - l2g/data/sim/__init__.py
      - l2g/grasp.py
      - l2g/io.py
      - ${paths.data}/eval
      - ${paths.data}/external/views
      - ${paths.data}/external/manifest.json
    params:    # the runs it reads (l2g.pipeline.studies.profile_runs) and the k levels
      - profile
      - evaluate.ks
      - train.models
      - train.deco_models
      - train.seeds
      - studies.ablation
      - studies.models
      - studies.m
      - studies.nn
      - studies.fraction_models
      - studies.fractions
    outs:
      - ${paths.reports}/tables.md:
          cache: false
      - ${paths.reports}/tables.csv:
          cache: false
      - ${paths.reports}/claims.md:
          cache: false
      - ${paths.reports}/figures:
          cache: false
      - ${paths.reports}/recordings/qualitative-external.rrd:
          cache: false
    metrics:   # the headline figures only (l2g.report.tables.headline): per main model, its
               # simulation success@10 (%) on the procedural test set. One path for every
               # profile (l2g.pipeline.main.DVC_METRICS; the profile's own copy is in its
               # reports folder), so `dvc exp show` lines a profile's experiment up with the
               # default; `l2g-exp repro --profile` keeps the workspace's as it was.
      - reports/headline.json:
          cache: false
