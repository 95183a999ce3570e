"""DVC stage `objects`: python stages/objects.py SET (see dvc.yaml and l2g.pipeline)."""

import sys

from l2g.pipeline.data import stage_main

if __name__ == "__main__":
    stage_main("objects", sys.argv[1:])
