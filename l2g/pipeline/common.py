"""What every stage family shares: the code and settings hashes per-object files carry,
the per-object metadata, the set and run names, and the folders of a profile's outputs."""

from __future__ import annotations

import atexit
import hashlib
import json
import os
import sys
from pathlib import Path

from l2g.config import (
    stage_hash,
)
from l2g.data.dataset import DataSet, DatasetError
from l2g.io import source_hash, write_json

# The library code each stage's outputs depend on (as dvc.yaml's deps): part of the hash
# that per-object files carry, so a change of code redoes them rather than resuming.
STAGE_CODE = {
    "objects": ("data/objects", "io.py"),
    "render": ("data/render.py",),
    "annotate": ("data/annotate.py", "grasp.py", "data/sim"),
}


# The layout of each stage's per-object files: bump when what a file holds changes, so
# files of the old layout are redone rather than resumed.
FILE_FORMAT = {"objects": 2, "render": 3, "annotate": 2}  # 2, 3, 2: no times inside


# Where a folder is named here (the tests set it for the smoke chain), each DVC stage process
# writes the l2g modules it imported, at its exit, to <folder>/<stage>.json: the code the stage
# ran, which tests/test_stage_deps.py checks against the stage's deps in dvc.yaml.
STAGE_MODULES_ENV = "L2G_STAGE_MODULES"


def record_stage_modules() -> None:
    """Called by each stage's entry point: with $L2G_STAGE_MODULES set and inside a DVC stage
    ($DVC_STAGE, e.g. train@l2g-0), write the stage's imported l2g modules when it exits."""
    folder, stage = os.environ.get(STAGE_MODULES_ENV), os.environ.get("DVC_STAGE")
    if not folder or not stage:
        return

    def write() -> None:
        names = sorted(m for m in sys.modules if m == "l2g" or m.startswith("l2g."))
        name = stage.replace("/", "_").replace(":", "_")
        write_json(Path(folder) / f"{name}.json", {"stage": stage, "modules": names})

    atexit.register(write)


def code_hash(stage: str) -> str:
    return source_hash(*STAGE_CODE[stage])


def _key(stage: str, *parts: object) -> str:
    """The hash per-object files of `stage` carry: config sections, inputs, code."""
    config = [p for p in parts if not isinstance(p, str)]
    inputs = "".join(p for p in parts if isinstance(p, str))
    return f"{stage_hash(*config)}-{inputs}-{code_hash(stage)}-v{FILE_FORMAT[stage]}"


def _meta_path(ds: DataSet, obj_id: str) -> Path:
    return ds.root / "meta" / f"{obj_id}.json"


def _cached_meta(ds: DataSet, obj_id: str, key: str) -> dict | None:
    path = _meta_path(ds, obj_id)
    if not path.exists():
        return None
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    files_ok = all(p.exists() for p in (ds.mesh(obj_id), ds.collision(obj_id), ds.urdf(obj_id)))
    return meta if meta.get("stage_hash") == key and files_ok else None


def _files_sha(ds: DataSet, obj_id: str) -> str:
    """Hash of an object's mesh and collision model: later stages redo an object when it changes."""
    digest = hashlib.sha256()
    for path in (ds.mesh(obj_id), ds.collision(obj_id)):
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _write_meta(ds: DataSet, meta: dict) -> None:
    write_json(_meta_path(ds, meta["id"]), meta)


def timing_folder(ds: DataSet, stage: str) -> Path:
    """Where a data stage keeps the time each object took: data/<set>/timings/<stage>/, one
    <id>.json per object, outside the folders DVC tracks, so that the per-object files
    (meta, views, grasps) are the same bytes on a rerun and a resumed stage still reports
    every object's time."""
    return ds.root / "timings" / stage


def timing_path(ds: DataSet, stage: str, obj_id: str) -> Path:
    return timing_folder(ds, stage) / f"{obj_id}.json"


def write_timing(ds: DataSet, stage: str, obj_id: str, **figures: float) -> None:
    write_json(timing_path(ds, stage, obj_id), {k: round(float(v), 3) for k, v in figures.items()})


def read_timing(ds: DataSet, stage: str, obj_id: str, name: str) -> float | None:
    """A figure write_timing kept (None when the object's time is not known: a set made
    before timings were kept apart, or imported)."""
    try:
        return float(json.loads(timing_path(ds, stage, obj_id).read_text())[name])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _prune_folder(folder: Path, keep: set[str], suffix: str) -> None:
    if folder.exists():
        for path in folder.glob(f"*{suffix}"):
            if path.name[: -len(suffix)] not in keep:
                path.unlink()


DATA_SETS = ("synthetic", "external")


def _read_report(path: Path) -> dict:
    """A stage's report (reports/data/<stage>-<set>.json), {} where the stage has not run; one
    that is not a JSON object is a DatasetError naming it (rerun the stage that writes it)."""
    if not path.exists():
        return {}
    try:
        report = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DatasetError(
            f"{path}: not valid JSON ({err}); rerun the stage that writes it"
        ) from None
    if not isinstance(report, dict):
        raise DatasetError(f"{path}: not a stage report (a JSON object); rerun its stage")
    return report


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}%"


TEST_SETS = ("synthetic", "external")  # the synthetic set's test split; every external object


def run_name(model: str, seed: int) -> str:
    """The name of a training run, as DVC's matrix names it: train@l2g-0 -> l2g-0."""
    return f"{model}-{seed}"


def dvc_stage_family(stage: str, model: str) -> str:
    """The DVC stage (train or evaluate) of a model: the DeCo models' are train_deco and
    evaluate_deco, which also depend on DeCo's code and weights."""
    from l2g.config import MODELS

    return f"{stage}_deco" if MODELS[model][1] == "deco" else stage


def torch_threads() -> int:
    import torch

    return int(torch.get_num_threads())


def study_experiments(study: str) -> tuple[str, ...]:
    """The MLflow experiments a study's runs are logged to: its own, and for the reference
    (the main run's settings at the study budget, which the ablation and the sweeps compare
    with) both of those, so that each experiment's compare view holds the whole study. A
    reference's training run is logged once, to the first (tagged study=reference)."""
    return ("ablation", "robustness") if study == "reference" else (study,)


def skipped_line(skip: dict) -> str:
    """A skipped mesh as one line, "SOURCE: REASON" (a reason that names its file already
    is not prefixed again)."""
    source, reason = skip.get("source"), str(skip["reason"])
    return reason if source and reason.startswith(f"{source}: ") else f"{source}: {reason}"
