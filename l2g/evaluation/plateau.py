"""Whether a training run ended on its plateau: the network evaluated on the validation
objects (never a test object) while it trains, as the budget study does.

A main run is evaluated at two of its checkpoints: the last one at or before three quarters
of its steps, and its end. Each point is the simulation success@10 of its grasps on the
first `evaluate.views_per_object` views of every validation object of the synthetic set,
views without a grasp counted as zero, at the authors' score threshold (the budget study's
headline figure, `l2g.studies.budget`). The run is on its plateau when the last quarter changed that
figure by at most FLAT points. The points are kept beside the checkpoint
(data/runs/<run>/plateau.json) as they are made, so an interrupted run that resumes past
its three-quarter point keeps it. That file is part of the run's DVC output and holds the
same bytes for the same run; the points' wall-clock seconds (the training's and the
evaluation's own, TIMES) go to a sidecar outside the output, data/runs/<run>.plateau.json.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from l2g.config import Config, EvaluateConfig, ModelConfig
from l2g.io import write_json

K = "10"  # the headline's k: success among the top 10% of a view's grasps
TIMES = ("seconds", "evaluation_seconds")  # a point's wall-clock figures: in the sidecar
FLAT = 0.03  # the plateau test: the last quarter changes validation success@10 by at most this


def validation_point(
    step: int,
    seconds: float,
    net: Any,
    model: ModelConfig,
    ecfg: EvaluateConfig,
    visible_radius: float,
    device: Any,
    data_root: Path,
    workers: int,
) -> dict[str, Any]:
    """The network at `step` (after `seconds` of training) on the validation objects:
    success@k, views without a grasp counted as zero too, coverage, grasps per view and the
    evaluation's own time."""
    from l2g.evaluation.evaluate import Predictor, evaluate_set

    tick = time.perf_counter()
    predictor = Predictor.of(net, model, ecfg, device)
    summary, _, _ = evaluate_set(
        predictor, Path(data_root), "synthetic", ecfg, visible_radius, workers, split="val"
    )
    return {
        "step": step,
        "seconds": round(seconds, 3),
        "views": summary["views"],
        "views_without_grasps": summary["views_without_grasps"],
        "grasps_per_view": summary["grasps_per_view"]["mean"],
        "success": summary["sim_success"],
        "success_zero": summary["counted_as_zero"]["sim_success"],
        "coverage": summary["coverage"],
        "evaluation_seconds": round(time.perf_counter() - tick, 3),
    }


def last_quarter_change(curve: list[dict[str, Any]]) -> float | None:
    """Validation success@10 (views without a grasp as zero) at the end of a run minus at
    three quarters of it (the latest evaluation at or before 3/4 of the steps)."""
    if len(curve) < 2:
        return None
    end = curve[-1]
    at = [p for p in curve[:-1] if p["step"] <= 0.75 * end["step"] + 1e-9]
    if not at:
        return None
    return end["success_zero"][K] - at[-1]["success_zero"][K]


def _read(path: Path) -> dict[str, Any]:
    """A JSON object from `path`; {} when it is missing or not one."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def check_steps(steps: int, checkpoint_every: int) -> tuple[int, ...]:
    """The steps a run of `steps` is evaluated at: the last checkpoint at or before three
    quarters of them (none when the first checkpoint comes later) and the last step."""
    quarter = (3 * steps // 4) // checkpoint_every * checkpoint_every
    return (quarter, steps) if 0 < quarter < steps else (steps,)


class PlateauCheck:
    """The training loop's on_checkpoint for a main run: a validation point at each of
    `check_steps`, written to `path` as it is made (resumed runs read the earlier ones)."""

    def __init__(
        self, config: Config, device: Any, data_root: Path, path: Path, workers: int = 1
    ) -> None:
        self.config, self.device, self.data_root = config, device, Path(data_root)
        self.path, self.workers = Path(path), workers
        self.steps = check_steps(config.train.steps, config.train.checkpoint_every)
        self.curve = self._kept()

    @property
    def sidecar(self) -> Path:
        """The points' times, beside the run's folder (outside DVC's output):
        data/runs/<run>.plateau.json for data/runs/<run>/plateau.json."""
        return self.path.parent.with_name(f"{self.path.parent.name}.plateau.json")

    def _kept(self) -> list[dict[str, Any]]:
        """The points an earlier, interrupted attempt of this run wrote (its steps only),
        with their times where the sidecar still has them."""
        kept, times = (_read(path) for path in (self.path, self.sidecar))
        if kept.get("steps") != list(self.steps):
            return []
        by_step = {t.get("step"): t for t in times.get("curve", []) if isinstance(t, dict)}
        return [
            {**p, **{k: by_step[p["step"]][k] for k in TIMES if k in by_step.get(p["step"], {})}}
            for p in kept.get("curve", [])
            if isinstance(p, dict) and p.get("step") in self.steps
        ]

    def __call__(self, step: int, seconds: float, net: Any) -> None:
        if step not in self.steps:
            return
        ecfg = self.config.evaluate
        point = validation_point(
            step, seconds, net, self.config.model, ecfg, self.config.train.visible_radius,
            self.device, self.data_root, self.workers,
        )  # fmt: skip
        self.curve = [p for p in self.curve if p["step"] < step] + [point]
        steps = list(self.steps)
        times = [{"step": p["step"], **{k: p[k] for k in TIMES if k in p}} for p in self.curve]
        write_json(self.sidecar, {"steps": steps, "curve": times})
        points = [{k: v for k, v in p.items() if k not in TIMES} for p in self.curve]
        write_json(self.path, {"steps": steps, "curve": points})

    def summary(self) -> dict[str, Any]:
        """The training report's block: the points, the last quarter's change and whether
        the run is flat (None when it has no three-quarter point)."""
        change = last_quarter_change(self.curve)
        views = self.curve[-1]["views"] if self.curve else 0
        return {
            "k": K,
            "views": views,
            "points": [
                {
                    "step": p["step"],
                    "success_zero": p["success_zero"][K],
                    "views_without_grasps": p["views_without_grasps"],
                }
                for p in self.curve
            ],
            "last_quarter_change": None if change is None else round(change, 4),
            "flat": None if change is None else abs(change) <= FLAT + 1e-12,
            "flat_within": FLAT,
        }

    def log(self, tracker: Any, run_id: str | None) -> None:
        """The points into the run's MLflow metrics, at their steps."""
        if tracker is None or not run_id:
            return
        for p in self.curve:
            tracker.log_metrics(
                run_id,
                {
                    f"val/plateau_sim_success_{K}_no_grasp_as_0": p["success_zero"][K],
                    "val/plateau_views_without_grasps": p["views_without_grasps"],
                },
                p["step"],
            )
