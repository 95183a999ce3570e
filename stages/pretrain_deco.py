"""DVC stage `pretrain_deco`: python stages/pretrain_deco.py (see dvc.yaml and l2g.pipeline)."""

import sys

from l2g.pipeline.main import model_stage_main

if __name__ == "__main__":
    model_stage_main("pretrain_deco", sys.argv[1:])
