"""DVC stage `evaluate`: python stages/evaluate.py MODEL SEED (see dvc.yaml and l2g.pipeline)."""

import sys

from l2g.pipeline.main import model_stage_main

if __name__ == "__main__":
    model_stage_main("evaluate", sys.argv[1:])
