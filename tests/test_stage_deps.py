"""Each DVC stage depends on the code it runs: every l2g module a stage process imported in the
smoke chain (recorded by l2g.pipeline.common.record_stage_modules) is a file or under a folder
among that stage's deps in dvc.yaml, but the few modules below whose code cannot change a
stage's outputs (EXEMPT, each with its reason)."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest
import yaml

from tests.conftest import ROOT, SmokeRun

# module -> why a change of its code cannot change what a stage writes under DVC's outputs
EXEMPT = {
    "l2g": "the package's docstring and version string",
    "l2g.config": "parses and range-checks params.yaml: the keys a stage reads are its params",
    "l2g.params": "reads params.yaml and a profile into l2g.config (as above)",
    "l2g.sets": "the data section of the config (as above)",
    "l2g.errors": "the error class of a bad key",
    "l2g.paths": "where the profile's folders are: dvc.yaml's outs name them",
    "l2g.workers.pool": "results never depend on the pool nor the number of workers",
    "l2g.workers.ray_backend": "the same work on Ray, byte for byte the pool's",
    "l2g.tracking.tracker": "MLflow runs and the commit tag, outside DVC's outputs",
}
# The trainings' plateau check evaluates checkpoints on the validation objects as the run trains;
# a finished run keeps its points, so the evaluation's code is not a training dep (dvc.yaml's
# train stage says so): an evaluation change re-evaluates the runs, it does not retrain them.
PLATEAU_CHECK = ("l2g.evaluation.evaluate", "l2g.data.sim")
EXEMPT_IN = {"train": PLATEAU_CHECK, "train_deco": PLATEAU_CHECK}


def _code_free(path: Path) -> bool:
    """A package __init__.py holding its docstring only: nothing that runs."""
    body = ast.parse(path.read_text()).body
    return all(isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant) for n in body)


def module_file(module: str) -> Path:
    path = ROOT / Path(*module.split("."))
    return path / "__init__.py" if path.is_dir() else path.with_suffix(".py")


def stage_deps(stage: str) -> list[str]:
    """The code deps of a stage addressed as DVC names it (train@l2g-0, budget/dvc.yaml:budget):
    its group's entry in dvc.yaml (or budget/dvc.yaml), without the ${...} data paths."""
    file, _, name = stage.rpartition(":")
    stages = yaml.safe_load((ROOT / (file or "dvc.yaml")).read_text())["stages"]
    entry = stages[name.split("@")[0]]
    deps = entry.get("do", entry)["deps"]
    return [d for d in deps if isinstance(d, str) and d.startswith(("l2g", "stages"))]


def uncovered(stage: str, modules: list[str]) -> list[str]:
    deps = stage_deps(stage)
    family = stage.rpartition(":")[2].split("@")[0]
    extra = EXEMPT_IN.get(family, ())
    missing = []
    for module in modules:
        path = module_file(module)
        rel = path.relative_to(ROOT).as_posix()
        if module in EXEMPT or (path.name == "__init__.py" and _code_free(path)):
            continue
        if any(module == e or module.startswith(e + ".") for e in extra):
            continue
        if not any(rel == d or rel.startswith(d.rstrip("/") + "/") for d in deps):
            missing.append(module)
    return missing


def test_a_module_outside_the_deps_is_found() -> None:
    """The check itself, on hand-made records: render's process holding the model code."""
    assert uncovered("render@synthetic", ["l2g.data.render", "l2g.config"]) == []
    assert uncovered("render@synthetic", ["l2g.models.gpnet"]) == ["l2g.models.gpnet"]
    assert uncovered("train@l2g-0", ["l2g.data"]) == []  # a docstring-only package
    assert uncovered("train@l2g-0", ["l2g.data.sim.trial"]) == []  # the plateau check
    assert uncovered("evaluate@l2g-0", ["l2g.report.tables"]) == ["l2g.report.tables"]


def test_every_stage_depends_on_the_code_it_ran(smoke_run: SmokeRun) -> None:
    records = sorted(smoke_run.stage_modules.glob("*.json"))
    ran = {json.loads(p.read_text())["stage"] for p in records}
    if not ran and smoke_run.reused:
        pytest.skip("the reused smoke clone ran no stage (L2G_SMOKE_REPO)")
    families = {s.split("@")[0] for s in ran}
    assert {"objects", "render", "annotate", "train", "evaluate", "report"} <= families
    wrong = {}
    for path in records:
        record = json.loads(path.read_text())
        missing = uncovered(record["stage"], record["modules"])
        if missing:
            wrong[record["stage"]] = missing
    assert wrong == {}
