# The budget study (l2g/budget.py), outside the default chain: `dvc repro budget/dvc.yaml`
# runs it on the default profile (the same as `l2g-exp budget`), after the default chain has
# made the data and DeCo's pretrained weights. Finished runs (reports/budget/*.json) are
# kept and reused, so an interrupted study resumes.
stages:
  budget:
    wdir: ..
    cmd: l2g-exp budget
    deps:
      - l2g/budget.py
      - l2g/plateau.py
      - l2g/train.py
      - l2g/losses.py
      - l2g/evaluate.py
      - l2g/studies.py
      - l2g/models
      - l2g/dataset.py
      - l2g/grasp.py
      - l2g/sim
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
