"""`l2g-exp bench ...`: benchmarks that print measured figures (simulator trials, rendering,
inference, a training step)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from l2g.cli.common import (
    PROFILE_HELP,
    JsonOpt,
    ParamsOpt,
    ProfileDataOpt,
    ProfileOpt,
    WorkersOpt,
    bench_app,
    check_device,
    check_model,
    device_of,
    fail,
    read_config,
    roots_of,
    worker_count,
)
from l2g.cli.runs import missing_data, profile_flag


@bench_app.command("sim")
def bench_sim(
    workers: int | None = WorkersOpt,
    candidates: int = typer.Option(
        1000, metavar="N", min=1, help="Candidates per bench object (8 objects)."
    ),
    sample: int = typer.Option(
        3000, metavar="N", min=1, help="Stratified sample for the agreement."
    ),
    no_agreement: bool = typer.Option(
        False,
        "--no-agreement/--agreement",
        help="Skip the (slow) faithful-mode labels (default: measure the agreement).",
    ),
    as_json: bool = JsonOpt,
) -> None:
    """Simulator speed (fast mode) and its agreement with the faithful GPNet protocol."""
    from l2g.bench import bench_sim as run

    r = run(worker_count(workers), candidates, sample, not no_agreement)
    if as_json:
        typer.echo(json.dumps(r))
        return
    typer.echo(
        f"fast mode, {r['trials']} procedural candidates: "
        f"{r['trials_per_s_per_core']:.0f} trials/s on one core, "
        f"{r['trials_per_s_all_workers']:.0f} trials/s on {r['workers']} workers "
        f"(x{r['speedup']:.2f})"
    )
    typer.echo(
        f"  {r['ms_per_full_trial']:.2f} ms per full close-and-lift trial, "
        f"{r['ms_per_start_collision']:.3f} ms per start collision"
    )
    typer.echo(f"  outcomes {r['count_by_outcome']}")
    if "agreement_fast_vs_faithful" in r:
        typer.echo(
            f"  agreement with faithful on {r['agreement_sample']} stratified candidates: "
            f"{100 * r['agreement_fast_vs_faithful']:.1f}% "
            f"({100 * r['agreement_reaching_close']:.1f}% of those reaching the close; "
            f"success label {100 * r['agreement_success_label']:.1f}%)"
        )
        typer.echo(f"  per fast outcome class: {r['agreement_per_class']}")


@bench_app.command("annotate")
def bench_annotate(
    workers: int | None = WorkersOpt,
    candidates: int = typer.Option(
        1000, metavar="N", min=9, help="Candidates per bench object (8 objects)."
    ),
    as_json: bool = JsonOpt,
) -> None:
    """The annotate stage's throughput on the local process pool and on Ray (workers.backend
    local and ray; a local Ray unless $RAY_ADDRESS or --ray-address names a cluster), on the
    same objects, and whether both label them byte for byte the same."""
    from l2g.bench import bench_annotate as run

    r = run(worker_count(workers), candidates)
    if as_json:
        typer.echo(json.dumps(r))
        return
    typer.echo(
        f"annotate, {r['objects']} objects, {r['trials']} trials on {r['workers']} workers: "
        f"local pool {r['local_trials_per_s']:.0f} trials/s, Ray {r['ray_trials_per_s']:.0f} "
        f"trials/s (x{r['ray_vs_local']:.2f}); Ray start-up {r['ray_startup_s']:.1f} s; "
        f"grasp files {'identical' if r['identical'] else 'DIFFERENT'}"
    )


@bench_app.command("render")
def bench_render(
    views: int = typer.Option(20, metavar="N", min=1, help="Views per bench object."),
    width: int = typer.Option(640, metavar="PX", min=1, help="Image width in pixels."),
    height: int = typer.Option(480, metavar="PX", min=1, help="Image height in pixels."),
    as_json: bool = JsonOpt,
) -> None:
    """ms per view of the ray-casting renderer (target: <= 60 ms at 640 x 480)."""
    from l2g.bench import bench_render as run

    result = run(views=views, width=width, height=height)
    if as_json:
        typer.echo(json.dumps(result))
        return
    typer.echo(
        f"render {result['width']}x{result['height']}: {result['ms_per_view']:.1f} ms per "
        f"view (median of {result['views']}, max {result['ms_per_view_max']:.1f} ms), "
        f"{result['points_per_view_median']:.0f} points per view"
    )


def _bench_models(specs: list[str], cfg, data_root: Path, seed: int) -> dict[str, Path | None]:
    """--model NAME[=CHECKPOINT] (default: every model of the profile) -> name -> the
    checkpoint to time: the one given, else the run's (`l2g.bench.run_checkpoint`, as
    `l2g-exp evaluate` reads it) when it exists, else None (fresh weights)."""
    from l2g.bench import run_checkpoint
    from l2g.config import MODELS

    models: dict[str, Path | None] = {}
    for spec in specs or [*cfg.train.models, *cfg.train.deco_models]:
        name, sep, path = spec.partition("=")
        if name not in MODELS:
            fail(f"--model {spec}: unknown model {name!r}; one of {', '.join(MODELS)}")
        if not sep:
            default = run_checkpoint(data_root, name, seed)
            models[name] = default if default.is_file() else None
        elif not path:
            fail(f"--model {spec}: no checkpoint after '='; NAME=CHECKPOINT or NAME alone")
        elif not Path(path).is_file():
            what = "a directory (pass its checkpoint.pt)" if Path(path).is_dir() else "no such file"
            fail(f"--model {spec}: {path}: {what}")
        else:
            models[name] = Path(path)
    return models


@bench_app.command("infer")
def bench_infer(
    model: list[str] = typer.Option(
        None,
        "--model",
        metavar="NAME[=CKPT]",
        help="A model to time, from the checkpoint CKPT if given (repeatable); default: every "
        "model of the profile (train.models, train.deco_models). Without CKPT, the run's "
        "checkpoint in the profile's data folder (runs/NAME-SEED/checkpoint.pt) when there is "
        "one, else fresh (untrained) weights, as the output and the JSON say.",
    ),
    views: int = typer.Option(
        5, metavar="N", min=1, help="Views per bench object (8 objects, 640 x 480)."
    ),
    device: str = typer.Option("cpu", metavar="DEVICE", help="cpu | cuda | cuda:N | auto."),
    fresh_proposal_cap: int | None = typer.Option(
        None,
        "--fresh-proposal-cap",
        metavar="N",
        min=0,
        help="GPNet with fresh weights scores at most this many proposals a cloud (0: every "
        "one of its ~10^5); default: the profile's evaluate.proposal_cap. A trained GPNet "
        "scores every proposal, as the timing stage.",
    ),
    seed: int | None = typer.Option(
        None, "--seed", metavar="N", min=0, help="The runs' seed (default: the profile's first)."
    ),
    params: Path = ParamsOpt,
    profile: str | None = ProfileOpt,
    data_root: Path | None = ProfileDataOpt,
    as_json: bool = JsonOpt,
) -> None:
    """Inference time per shape, raw cloud to grasps, on fixed rendered clouds; progress per
    model and cloud on stderr."""
    check_device(device, "--device")
    cfg = read_config(params, profile)
    data_root, _ = roots_of(cfg, data_root)
    seed = cfg.train.seeds[0] if seed is None else seed
    models = _bench_models(model, cfg, data_root, seed)
    device_of(device, "--device")
    from l2g.bench import FRESH, run_checkpoint, timed_as
    from l2g.bench import bench_infer as run

    result = run(
        models, cfg, views=views, device=device, fresh_proposal_cap=fresh_proposal_cap,
        progress=True,
    )  # fmt: skip
    if as_json:
        typer.echo(json.dumps(result))
        return
    for name, r in result.items():
        proposals = ""
        if "proposals_mean" in r:
            proposals = f", {r['scored_mean']:.0f} of {r['proposals_mean']:.0f} scored"
        typer.echo(
            f"{name} ({timed_as(r)}{proposals}): median {r['median_ms']:.1f} ms per shape "
            f"(min {r['min_ms']:.1f}, max {r['max_ms']:.1f}) over {r['clouds']} clouds of "
            f"{r['points']} points"
        )
    fresh = [name for name, r in result.items() if r["weights"] == FRESH]
    if fresh:
        where = run_checkpoint(data_root, "MODEL", seed)
        typer.echo(
            f"fresh weights: {', '.join(fresh)} (no {where}): the network's cost, not a trained "
            f"model's; train one with `l2g-exp train MODEL --seed {seed}{profile_flag(profile)}`"
        )


@bench_app.command("step")
def bench_step(
    model: list[str] = typer.Option(
        None,
        "--model",
        metavar="MODEL",
        help="Only this model (repeatable); default: every model of the profile.",
    ),
    steps: int = typer.Option(20, metavar="N", min=1, help="Timed steps (and as many profiled)."),
    warmup: int = typer.Option(3, metavar="N", min=0, help="Untimed steps first."),
    top: int = typer.Option(12, metavar="N", min=1, help="Operators listed by self CPU time."),
    params: Path = ParamsOpt,
    profile: str | None = ProfileOpt,
    data_root: Path | None = ProfileDataOpt,
    as_json: bool = JsonOpt,
) -> None:
    """Where a training step's time goes, per model: batching, forward, backward, optimiser;
    the forward time of each part of the network; the top operators (torch.profiler). On the
    profile's training views (its batch size and cloud)."""
    chosen = [check_model(m) for m in model or []]
    cfg = read_config(params, profile)
    data_root, _ = roots_of(cfg, data_root)
    names = chosen or [*cfg.train.models, *cfg.train.deco_models]
    check_device(cfg.train.device, "train.device")
    manifest = data_root / "synthetic" / "manifest.json"
    if not manifest.is_file():
        fail(missing_data(str(manifest), data_root, profile, params))
    from l2g.data.dataset import DataSet

    DataSet(data_root / "synthetic").read_manifest()
    device_of(cfg.train.device, "train.device")
    from l2g.bench import bench_step as run

    result = run(cfg, names, data_root, steps=steps, warmup=warmup, top=top, progress=True)
    if as_json:
        typer.echo(json.dumps(result))
        return
    for name, r in result.items():
        phases = ", ".join(f"{k} {v:.1f}" for k, v in r["phases_ms"].items())
        parts = ", ".join(f"{k} {v:.1f}" for k, v in r["forward_parts_ms"].items())
        typer.echo(
            f"{name} (batch {r['batch_size']} of {r['points']} points, {r['threads']} threads, "
            f"weights {r['weights']}): {r['step_ms']:.1f} ms a step ({phases} ms); forward by "
            f"part: {parts} ms"
        )
        for op in r["top_ops"]:
            typer.echo(
                f"  {op['op']:<32} {100 * op['self_share']:5.1f}%  "
                f"{op['self_ms_per_step']:7.1f} ms a step  {op['calls_per_step']:.0f} calls"
            )


@bench_app.command("scale")
def bench_scale(
    params: Path = ParamsOpt,
    profile: str = typer.Option(
        "paper",
        "--profile",
        metavar="NAME",
        help=f"The profile costed (its sizes): {PROFILE_HELP}.",
    ),
    reports_root: Path = typer.Option(
        Path("reports"),
        "--reports-root",
        metavar="DIR",
        file_okay=False,
        help="The run whose stage reports give the per-unit costs (reports/data, timing.json).",
    ),
    grasps_per_view: float = typer.Option(
        100.0,
        metavar="N",
        min=1.0,
        help="Simulated grasps per evaluated view (assumed: not measured).",
    ),
    gpu_shapes_per_s: float = typer.Option(
        3.1,
        metavar="X",
        min=0.01,
        help="Training shapes a second on one GPU (assumed: the authors').",
    ),
    workers: list[int] = typer.Option(
        [1, 8, 64], "--workers", metavar="N", min=1, help="Worker cores."
    ),
    gpus: list[int] = typer.Option([1, 8], "--gpus", metavar="N", min=1, help="GPUs."),
) -> None:
    """A profile's wall time on paper (l2g/studies/scale.py): its units of work x the per-unit costs
    measured here, over worker cores (objects, rendering, annotation, evaluation) and GPUs
    (training, at an assumed GPU speed), as two Markdown tables."""
    from l2g.studies.scale import measured_rates, table

    cfg = read_config(params, profile)
    try:
        rates = measured_rates(reports_root, grasps_per_view, gpu_shapes_per_s)
        text = table(cfg, rates, workers, gpus)
    except ValueError as err:
        fail(str(err))
    typer.echo(text)


# ------------------------------------------------------------------ models
