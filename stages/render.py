"""DVC stage `render`: python stages/render.py SET (see dvc.yaml and l2g.pipeline)."""

import sys

from l2g.pipeline.data import stage_main

if __name__ == "__main__":
    stage_main("render", sys.argv[1:])
