"""One function per stage: (config, paths) -> outputs written, in one module per stage family
(dvc.yaml's groups): common, objects, data (render, annotate, reports), models (pretrain,
train, evaluate), studies (the study runs, timing, report).

The DVC stages (stages/*.py) and the CLI (`l2g-exp data ...`) call these same functions.
Each stage works object by object in worker processes, writes every file atomically and
tags it with the hash of what made it, so an interrupted stage resumes where it stopped
and a rerun with unchanged inputs redoes nothing.

The package itself imports nothing: a stage process imports the one module of its family (and
what that module needs), so a data stage never loads torch and each stage's code is what
dvc.yaml lists among its deps. The pipeline may import every other sub-package of l2g but the
CLI.
"""
