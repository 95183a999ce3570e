"""DVC stage `timing`: python stages/timing.py (see dvc.yaml and l2g.pipeline)."""

from l2g.pipeline.main import model_stage_main

if __name__ == "__main__":
    model_stage_main("timing", [])
