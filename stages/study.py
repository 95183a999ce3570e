"""DVC study stages (reference, ablation, robustness_m, robustness_nn, fractions):
python stages/study.py KEY SEED, KEY a study run of l2g.studies.runs (e.g. l2g.fps, gpnet.f0.25)."""

import sys

from l2g.pipeline.main import model_stage_main

if __name__ == "__main__":
    model_stage_main("study", sys.argv[1:])
