"""DVC stage `import_released`: python stages/import_released.py SET (see dvc.yaml and
l2g.pipeline): the folder of data.released.SET in the released layout read into data/SET."""

import sys

from l2g.pipeline.data import stage_main

if __name__ == "__main__":
    stage_main("import", sys.argv[1:])
