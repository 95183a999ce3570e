"""DVC stage `train`: python stages/train.py MODEL SEED (see dvc.yaml and l2g.pipeline)."""

import sys

from l2g.pipeline.main import model_stage_main

if __name__ == "__main__":
    model_stage_main("train", sys.argv[1:])
