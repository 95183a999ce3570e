# The budget study (l2g/studies/budget.py), outside the default chain: `dvc repro budget/dvc.yaml`
# runs it on the default profile (the same as `l2g-exp budget`), after the default chain has
# made the data and DeCo's pretrained weights. Finished runs (reports/budget/*.json) are
# kept and reused, so an interrupted study resumes.
stages:
  budget:
    wdir: ..
    cmd: l2g-exp budget
    deps:
      - l2g/studies/budget.py
      - l2g/evaluation/plateau.py
      - l2g/training/train.py
      - l2g/training/losses.py
      - l2g/evaluation/evaluate.py
      - l2g/studies/runs.py
      - l2g/models
      - l2g/data/dataset.py
      - l2g/grasp.py
      - l2g/data/sim
      - l2g/data/render.py
      - l2g/training/examples.py
      - l2g/training/precompute.py
      - l2g/training/build.py
      - l2g/training/checkpoints.py
      - l2g/training/pretrain.py
      - l2g/device.py
      - l2g/distributed.py
      - l2g/io.py
      - data/synthetic/manifest.json
      - data/synthetic/views
      - data/synthetic/grasps
      - data/synthetic/urdf
      - data/pretrain/deco.pt
    params:
      - budget
      - model
      - train
      - evaluate
    outs:
      - reports/budget:
          cache: false
          persist: true
      - reports/budget.md:
          cache: false
