"""The budget study: which settings train each model best in a fixed CPU time.

A reproduction on a small budget says something only when each run has trained until its
validation curve has flattened, at a scale chosen for that budget. For each model of
`budget.models` and each setting of `budget.settings` (l2g.config.BudgetSetting: cloud
points with m and nn in proportion, SA centres, encoder width, batch size, lr and its
halvings, the temperature's lr and floor), a run:

1. times `budget.probe_steps` training steps of that setting (a throwaway run) and sizes
   itself to `budget.seconds` of training: steps = seconds / seconds per step, rounded down
   to a multiple of `budget.evals`;
2. trains that many steps on the profile's schedule annealed within them
   (`l2g.studies.runs.annealed`, as the study runs), logged to the MLflow experiment `budget`;
3. at `budget.evals` evenly spaced checkpoints evaluates the network on the synthetic set's
   validation objects (the first `budget.views_per_object` views of each) exactly as the
   evaluate stage does the test objects: simulation success@k (views without a grasp left
   out, and counted as zero), views without a grasp, grasps kept per view, coverage; and
   the validation loss of the training loop.

Nothing here reads a test object. Each run's curve is kept in <reports>/budget/<run>.json
(a finished run with the same settings is not run again), and `write_report` draws one
PNG per model and writes <reports>/budget.md: every setting's final figures, how much its
last quarter of training changed validation success@10 (the plateau test: at most 3
points), and the setting each model would take (`choose`) with the reason.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from l2g.config import MODELS, BudgetSetting, Config, ConfigError
from l2g.evaluation.plateau import FLAT, K, last_quarter_change, validation_point
from l2g.io import write_json, write_text
from l2g.tracking.tracker import params_hash

MAX_STEPS_FACTOR = 50  # a budget run takes at most this many times the main runs' steps


def setting_config(config: Config, setting: BudgetSetting) -> Config:
    """The profile's config with a setting's changes: points also scales m and nn (m / N
    and nn / N kept); lr_halvings sets lr_halve_every to train.steps / (halvings + 1)."""
    model, train = config.model, config.train
    l2g = model.l2g
    if setting.points is not None:
        share = setting.points / model.points
        l2g = dataclasses.replace(
            l2g, m=max(1, round(l2g.m * share)), nn=max(1, round(l2g.nn * share))
        )
    if setting.sigma_floor is not None:
        l2g = dataclasses.replace(l2g, sigma_floor=setting.sigma_floor)
    encoder = model.encoder
    for key in ("npoint_factor", "width_factor"):
        if getattr(setting, key) is not None:
            encoder = dataclasses.replace(encoder, **{key: getattr(setting, key)})
    model = dataclasses.replace(
        model, points=setting.points or model.points, encoder=encoder, l2g=l2g
    )
    for key in ("batch_size", "lr", "t_lr"):
        if getattr(setting, key) is not None:
            train = dataclasses.replace(train, **{key: getattr(setting, key)})
    if setting.lr_halvings is not None:
        every = max(1, math.ceil(train.steps / (setting.lr_halvings + 1)))
        train = dataclasses.replace(train, lr_halve_every=every)
    return dataclasses.replace(config, model=model, train=train)


def uses(model: str) -> set[str]:
    """The setting keys that change a model: the PointNet++ encoder's sizes do not reach a
    DeCo model, nor L2G's sampler settings GPNet."""
    keys = {f.name for f in dataclasses.fields(BudgetSetting)}
    if MODELS[model][1] == "deco":
        keys -= {"npoint_factor", "width_factor"}
    if MODELS[model][0] != "l2g":
        keys -= {"t_lr", "sigma_floor"}
    return keys


def runs(config: Config, models: Sequence[str] = (), settings: Sequence[str] = ()) -> list:
    """(model, setting name, setting) of the study, in order; a setting that changes nothing
    a model uses is left out for that model (it would repeat its default run)."""
    models = tuple(models) or config.budget.models
    names = tuple(settings) or tuple(config.budget.settings)
    unknown = sorted(set(names) - set(config.budget.settings))
    if unknown:
        raise ConfigError(
            f"budget settings {unknown} are not in budget.settings "
            f"({sorted(config.budget.settings)})"
        )
    bad = sorted(set(models) - set(MODELS))
    if bad:
        raise ConfigError(f"budget models {bad} unknown; known {sorted(MODELS)}")
    out, seen = [], set()
    for model in models:
        for name in names:
            setting = config.budget.settings[name]
            changed = {k: v for k, v in dataclasses.asdict(setting).items() if v is not None}
            effective = tuple(sorted((k, v) for k, v in changed.items() if k in uses(model)))
            if (model, effective) in seen:
                continue
            seen.add((model, effective))
            out.append((model, name, setting))
    return out


def run_key(model: str, name: str) -> str:
    return f"{model}.{name}"


def sized_steps(
    seconds: float, per_step: float, evals: int, log_every: int, most: int
) -> tuple[int, int]:
    """(steps, evaluate every): the steps that fill `seconds` at `per_step` (at most `most`),
    as `evals` equal parts whose length is a multiple of the logging interval (at least one
    step each)."""
    if not (math.isfinite(per_step) and per_step > 0):
        raise ValueError(f"the probe measured {per_step} s a step; cannot size the run")
    steps = max(evals, min(most, int(seconds / per_step)))
    log = max(1, min(log_every, steps // evals))
    every = max(log, (steps // evals) // log * log)
    return every * evals, every


def _probe(
    cfg: Config, model: str, seed: int, data_root: Path, cache: Path, pretrained: Path | None
) -> float:
    """Seconds per training step of `cfg`: a throwaway run of 2 x probe_steps steps, the
    median step of the second half by the loop's own clock. The first steps pay a warm-up
    (allocations, the mapped cache's first reads) that made an 8-step mean up to 2.7x a
    run's real step (L2G+DeCo at 1024 points: 0.51 s against 0.19), and single steps
    vary, so neither the warm-up nor a slow step sizes the run."""
    from l2g.training.train import train

    steps = 2 * cfg.budget.probe_steps
    probe = dataclasses.replace(
        cfg,  # the hook at every step; the validation losses only once, at the end
        train=dataclasses.replace(cfg.train, steps=steps, checkpoint_every=1, log_every=steps),
    )
    clock: list[float] = []
    with tempfile.TemporaryDirectory(prefix="l2g-budget-probe-") as tmp:
        train(
            probe, model, seed, data_root, Path(tmp) / "run", None, progress=False,
            pretrained=pretrained, cache=cache,
            on_checkpoint=lambda _step, seconds, _net: clock.append(seconds),
        )  # fmt: skip
    return float(np.median(np.diff(clock)[-cfg.budget.probe_steps :]))


def _finished(path: Path, digest: str) -> dict[str, Any] | None:
    """The run's report at `path` when it was made with the same settings (`digest`)."""
    if not path.is_file():
        return None
    try:
        done = json.loads(path.read_text())
    except ValueError:
        return None
    return done if done.get("params_hash") == digest else None


def _validator(
    run_cfg: Config, ecfg: Any, device: Any, data_root: Path, workers: int, curve: list
) -> Callable[[int, float, Any], None]:
    """The training loop's on_checkpoint: the network evaluated on the validation objects at
    that step (`l2g.evaluation.plateau.validation_point`), appended to `curve`."""

    def evaluate(step: int, seconds: float, net: Any) -> None:
        radius = run_cfg.train.visible_radius
        point = validation_point(
            step, seconds, net, run_cfg.model, ecfg, radius, device, data_root, workers
        )
        curve.append(point)

    return evaluate


def _log_curve(tracker: Any, run_id: str, curve: list[dict[str, Any]]) -> None:
    """The validation curve into the run's MLflow metrics, at each point's step."""
    for point in curve:
        tracker.log_metrics(
            run_id,
            {
                f"val/sim_success_{K}": point["success"][K],
                f"val/sim_success_{K}_no_grasp_as_0": point["success_zero"][K],
                "val/views_without_grasps": point["views_without_grasps"],
                "val/grasps_per_view": point["grasps_per_view"],
            },
            point["step"],
        )


def _settings(run_cfg: Config) -> dict[str, Any]:
    """The settings a budget run trades against each other, as it ran them."""
    model, tc = run_cfg.model, run_cfg.train
    return {
        "points": model.points,
        "npoint_factor": model.encoder.npoint_factor,
        "width_factor": model.encoder.width_factor,
        "m": model.l2g.m,
        "nn": model.l2g.nn,
        "batch_size": tc.batch_size,
        "lr": tc.lr,
        "lr_halve_every": tc.lr_halve_every,
        "t_lr": tc.t_lr,
        "sigma_floor": model.l2g.sigma_floor,
    }


def budget_run(
    config: Config,
    model: str,
    name: str,
    setting: BudgetSetting,
    data_root: Path,
    reports_root: Path,
    tracker: Any | None = None,
    workers: int = 1,
    progress: bool = True,
    force: bool = False,
) -> dict[str, Any]:
    """One run of the study (module docstring), written to <reports>/budget/<model>.<name>.json
    and returned; a finished one with the same settings is read back instead. (One function,
    ~90 lines: identity, probe, step sizing, training with validation and the report read in
    the order they run; each part is a helper already.)"""
    from l2g.device import denormals_flushed, resolve_device
    from l2g.paths import cache_folder, pretrained_path, project_root
    from l2g.studies.runs import annealed
    from l2g.tracking.tracker import git_commit
    from l2g.training.train import train

    key = run_key(model, name)
    path = Path(reports_root) / "budget" / f"{key}.json"
    cfg = setting_config(config, setting)
    budget = config.budget
    seed = config.train.seeds[0]
    identity = {
        "model": model,
        "seed": seed,
        "seconds": budget.seconds,
        "evals": budget.evals,
        "views_per_object": budget.views_per_object,
        "config": dataclasses.asdict(cfg),
    }
    digest = params_hash(identity)
    done = None if force else _finished(path, digest)
    if done is not None:
        return done
    data_root = Path(data_root)
    cache = cache_folder(data_root)
    pretrained = pretrained_path(data_root) if MODELS[model][2] == "pretrained" else None
    if pretrained is not None and not pretrained.is_file():
        raise FileNotFoundError(
            f"{pretrained}: {model} starts from DeCo's pretrained weights; run "
            "`dvc repro pretrain_deco` first"
        )
    device = resolve_device(cfg.train.device)
    with denormals_flushed():
        per_step = _probe(cfg, model, seed, data_root, cache, pretrained)
        most = MAX_STEPS_FACTOR * config.train.steps
        steps, every = sized_steps(
            budget.seconds, per_step, budget.evals, cfg.train.log_every, most
        )
        tc = dataclasses.replace(
            annealed(cfg.train, steps),
            checkpoint_every=every,
            log_every=min(cfg.train.log_every, every),
        )
        run_cfg = dataclasses.replace(cfg, train=tc)
        ecfg = dataclasses.replace(cfg.evaluate, views_per_object=budget.views_per_object)
        curve: list[dict[str, Any]] = []
        evaluate = _validator(run_cfg, ecfg, device, data_root, workers, curve)
        with tempfile.TemporaryDirectory(prefix=f"l2g-budget-{key}-") as tmp:
            result = train(
                run_cfg, model, seed, data_root, Path(tmp) / "run", tracker,
                tags={"study": "budget", "budget_setting": name, "budget_seconds": budget.seconds},
                progress=progress, pretrained=pretrained, experiment="budget", label=key,
                cache=cache, on_checkpoint=evaluate,
            )  # fmt: skip
        losses = {row["step"]: row.get("val_loss") for row in result.history}
        for point in curve:
            point["val_loss"] = losses.get(point["step"])
        if tracker is not None and result.run_id:
            _log_curve(tracker, result.run_id, curve)
        change = last_quarter_change(curve)
        report = {
            "run": key,
            "model": model,
            "setting": name,
            "changes": {k: v for k, v in dataclasses.asdict(setting).items() if v is not None},
            "profile": config.profile,
            "seed": seed,
            "params_hash": digest,
            "budget_seconds": budget.seconds,
            "probe_seconds_per_step": float(f"{per_step:.4g}"),
            "steps": steps,
            # the loop's own clock at its last step (the training report rounds it to 0.1 s)
            "train_seconds": curve[-1]["seconds"] if curve else float(result.report["seconds"]),
            "settings": _settings(run_cfg),
            "curve": curve,
            "last_quarter_change": change,
            "flat": change is not None and abs(change) <= FLAT + 1e-12,
            "mlflow_run_id": result.run_id,
            "commit": git_commit(project_root(Path(reports_root))),
        }
        write_json(path, report)
        return report


def read_runs(reports_root: Path, profile: str | None = None) -> list[dict[str, Any]]:
    """Every finished budget run under <reports>/budget/ (of `profile` when given)."""
    out = []
    for path in sorted((Path(reports_root) / "budget").glob("*.json")):
        try:
            run = json.loads(path.read_text())
        except ValueError as err:
            raise ValueError(f"{path}: not a budget run's JSON ({err})") from None
        if not isinstance(run, dict) or not isinstance(run.get("curve"), list):
            raise ValueError(f"{path}: not a budget run's JSON (no curve)")
        if not run["curve"] or not all(
            isinstance(point, dict) and K in point.get("success_zero", {}) for point in run["curve"]
        ):
            raise ValueError(f"{path}: a budget run without validation points; rerun it (--force)")
        if profile is None or run.get("profile") == profile:
            out.append(run)
    return out


def final(run: dict[str, Any]) -> dict[str, Any]:
    return run["curve"][-1] if run["curve"] else {}


def choose(model_runs: Sequence[dict[str, Any]]) -> tuple[dict[str, Any], str]:
    """The setting a model would take and why: the highest final validation success@10 with
    views without a grasp as zero. A run flat at a low level is no better for being flat,
    so the plateau test does not filter; it says whether more budget would still move the
    chosen one."""
    best = max(
        model_runs, key=lambda r: (final(r)["success_zero"][K], -final(r)["views_without_grasps"])
    )
    score = 100 * final(best)["success_zero"][K]
    why = f"the highest final validation success@{K} (no grasp as 0), {score:.1f}%, " + (
        "on its plateau"
        if best["flat"]
        else "not yet on its plateau (a longer budget would still change it)"
    )
    return best, why


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f}"


def write_report(
    reports_root: Path, profile: str, commit: str, current: str = "default"
) -> list[Path]:
    """<reports>/budget.md and one PNG per model (<reports>/budget/<model>.png) from the
    finished runs of `profile`; returns the files written."""
    runs_ = read_runs(reports_root, profile)
    if not runs_:
        raise ValueError(f"{Path(reports_root) / 'budget'}: no budget runs of profile {profile!r}")
    by_model: dict[str, list[dict]] = {}
    order = list(MODELS)
    for run in sorted(runs_, key=lambda r: (order.index(r["model"]), r["setting"] != "default")):
        by_model.setdefault(run["model"], []).append(run)
    written = [plot(model, model_runs, Path(reports_root) / "budget" / f"{model}.png")
               for model, model_runs in by_model.items()]  # fmt: skip
    seconds = sorted({r["budget_seconds"] for r in runs_})
    lines = [
        "# The budget study",
        "",
        f"Profile `{profile}`, commit `{commit}`. Written by `l2g-exp budget` from "
        "reports/budget/*.json. Each model trained under each setting for "
        f"{', '.join(f'{s:g}' for s in seconds)} s of training on this machine (steps sized "
        "from a timed probe, the schedule annealed within them), evaluated on the synthetic "
        "set's validation objects only (never a test object) at evenly spaced checkpoints: "
        f"simulation success@{K} with views without a grasp counted as zero (the headline), "
        "without them, views without a grasp, grasps kept per view and the validation loss. "
        f"A run is on its plateau when its last quarter changed success@{K} by at most "
        f"{100 * FLAT:.0f} points. Curves: reports/budget/<model>.png; MLflow experiment "
        "`budget`.",
        "",
    ]
    header = ["setting", "changes", "points", "m", "nn", "batch", "s/step", "steps",
              f"val success@{K} (no grasp as 0)", f"val success@{K}", "views without a grasp",
              "grasps kept per view", "val loss", "last quarter", "plateau"]  # fmt: skip
    for model, model_runs in by_model.items():
        best, why = choose(model_runs)
        lines += [f"## {model}", "", "| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
        for r in model_runs:
            end, s = final(r), r["settings"]
            changes = ", ".join(f"{k} {v:g}" for k, v in r["changes"].items()) or "-"
            loss = end.get("val_loss")
            cells = [
                r["setting"], changes, str(s["points"]), str(s["m"]), str(s["nn"]),
                str(s["batch_size"]), f"{r['probe_seconds_per_step']:.3f}", str(r["steps"]),
                _pct(end["success_zero"][K]), _pct(end["success"][K]),
                f"{end['views_without_grasps']} of {end['views']}",
                f"{end['grasps_per_view']:.1f}", "-" if loss is None else f"{loss:.3f}",
                "-" if r["last_quarter_change"] is None
                else f"{100 * r['last_quarter_change']:+.1f}",
                "yes" if r["flat"] else "no",
            ]  # fmt: skip
            lines.append("| " + " | ".join(cells) + " |")
        lines += ["", f"Chosen: **{best['setting']}**, {why}."]
        if best["setting"] != current:
            lines.append(f"The profile's own settings are the `{current}` row.")
        base = next((r["settings"] for r in model_runs if r["setting"] == current), None)
        small = [r for r in model_runs if base and r["settings"]["points"] < base["points"]]
        wide = [r for r in model_runs if r["settings"]["width_factor"] >= 1.0]
        if small and wide:
            a, b = max(small, key=lambda r: final(r)["success_zero"][K]), wide[0]
            verdict = (
                "beats"
                if final(a)["success_zero"][K] > final(b)["success_zero"][K]
                else ("does not beat")
            )
            lines.append(
                f"Scaled down ({a['setting']}, {_pct(final(a)['success_zero'][K])}%, plateau "
                f"{'yes' if a['flat'] else 'no'}) {verdict} the paper's widths ({b['setting']}, "
                f"{_pct(final(b)['success_zero'][K])}%, plateau {'yes' if b['flat'] else 'no'}) "
                "at this budget."
            )
        lines.append("")
    path = Path(reports_root) / "budget.md"
    write_text(path, "\n".join(lines))
    return [path, *written]


def plot(model: str, model_runs: Sequence[dict[str, Any]], path: Path) -> Path:
    """One model's validation curves against training seconds: success@10 with views without
    a grasp as zero, views without a grasp, the validation loss; one line per setting."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from l2g.io import atomic_path

    fig, axes = plt.subplots(1, 3, figsize=(11, 3.2), constrained_layout=True)
    for r in model_runs:
        xs = [p["seconds"] for p in r["curve"]]
        axes[0].plot(xs, [100 * p["success_zero"][K] for p in r["curve"]], marker="o",
                     label=r["setting"])  # fmt: skip
        axes[1].plot(xs, [p["views_without_grasps"] for p in r["curve"]], marker="o")
        axes[2].plot(xs, [p.get("val_loss") or math.nan for p in r["curve"]], marker="o")
    titles = (f"val success@{K}, no grasp as 0 (%)", "val views without a grasp", "val loss")
    for ax, title in zip(axes, titles, strict=True):
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("training seconds", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Budget study: {model}", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path
