"""One function per stage: (config, paths) -> outputs written, in one module per stage family
(dvc.yaml's groups): common, objects, data (render, annotate, reports), models (pretrain,
train, evaluate), studies (the study runs, timing, report).

The DVC stages (stages/*.py) and the CLI (`l2g-exp data ...`) call these same functions.
Each stage works object by object in worker processes, writes every file atomically and
tags it with the hash of what made it, so an interrupted stage resumes where it stopped
and a rerun with unchanged inputs redoes nothing.
"""

from __future__ import annotations

from l2g.pipeline.common import (
    DATA_SETS,
    FILE_FORMAT,
    STAGE_CODE,
    TEST_SETS,
    _key,
    cache_folder,
    code_hash,
    dvc_stage_family,
    pretrained_path,
    project_root,
    run_name,
    study_experiments,
    torch_threads,
)
from l2g.pipeline.data import (
    DATA_STAGES,
    annotate_set,
    annotation_report,
    data_report,
    data_stats,
    render_set,
    run_data_stage,
    stage_main,
)
from l2g.pipeline.main import model_stage_main
from l2g.pipeline.models import (
    _flat_metrics,
    evaluate_run,
    evaluate_stage,
    pretrain_stage,
    train_stage,
)
from l2g.pipeline.objects import (
    MESH_SUFFIXES,
    build_external,
    build_synthetic,
    import_meshes,
    objects_report,
)
from l2g.pipeline.studies import (
    report_stage,
    study_dvc_stage,
    study_stage,
    timing_clouds,
    timing_stage,
)

__all__ = [
    "_flat_metrics",
    "_key",
    "annotate_set",
    "annotation_report",
    "build_external",
    "build_synthetic",
    "cache_folder",
    "code_hash",
    "data_report",
    "DATA_SETS",
    "DATA_STAGES",
    "data_stats",
    "dvc_stage_family",
    "evaluate_run",
    "evaluate_stage",
    "FILE_FORMAT",
    "import_meshes",
    "MESH_SUFFIXES",
    "model_stage_main",
    "objects_report",
    "pretrain_stage",
    "pretrained_path",
    "project_root",
    "render_set",
    "report_stage",
    "run_data_stage",
    "run_name",
    "STAGE_CODE",
    "stage_main",
    "study_dvc_stage",
    "study_experiments",
    "study_stage",
    "TEST_SETS",
    "timing_clouds",
    "timing_stage",
    "torch_threads",
    "train_stage",
]
