"""Benchmarks behind `l2g-exp bench ...`: each returns a dict of measured figures.

The bench objects are fixed: one procedural training-range object per category, generated
from a fixed seed into a temporary folder, with antipodal candidates from the annotator —
the same kind of candidates the annotate stage labels.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from l2g.config import CATEGORIES, Config
from l2g.workers.pool import object_rng

if TYPE_CHECKING:
    from l2g.evaluation.evaluate import Predictor

BENCH_SEED = 12345


def bench_objects(folder: Path, categories: tuple[str, ...] = CATEGORIES) -> list[dict]:
    """Write one procedural object per category under `folder`; their manifest entries."""
    from l2g.data.dataset import DataSet
    from l2g.data.objects.build import write_object
    from l2g.data.objects.procedural import generate

    ds = DataSet(Path(folder))
    objects = []
    for cat in categories:
        obj = generate(cat, object_rng(BENCH_SEED, cat), "train")
        obj_id = f"bench-{cat}"
        write_object(ds.root, obj_id, obj.mesh, obj.parts)
        objects.append(
            {"id": obj_id, "category": cat, "mesh": obj.mesh, "urdf": str(ds.urdf(obj_id))}
        )
    return objects


def bench_views(views: int, categories: tuple[str, ...] = CATEGORIES) -> Iterator[tuple]:
    """Per bench object, a Renderer and `views` camera poses on the upper hemisphere (20-70
    degrees of elevation, 0.45-0.6 m away), from the fixed bench seed."""
    from l2g.data.render import Renderer, sample_camera_poses

    with tempfile.TemporaryDirectory() as tmp:
        for obj in bench_objects(Path(tmp), categories):
            mesh = obj["mesh"]
            rng = object_rng(BENCH_SEED, obj["id"])
            poses = sample_camera_poses(
                views, rng, (20.0, 70.0), (0.45, 0.6), (0.0, 0.0, float(mesh.bounds[1, 2]) / 2)
            )
            yield Renderer(mesh), poses


def bench_render(
    views: int = 20,
    width: int = 640,
    height: int = 480,
    fov_y_deg: float = 45.0,
    categories: tuple[str, ...] = CATEGORIES,
) -> dict:
    """ms per view (ray casting + back-projection + table removal), after a warm-up."""
    from l2g.data.render import Intrinsics, depth_to_points, remove_table

    intrinsics = Intrinsics.from_fov(width, height, fov_y_deg)
    times, points = [], []
    for renderer, poses in bench_views(views, categories):
        renderer.render(poses[0], intrinsics)  # warm-up: ray buffers, BVH caches
        for pose in poses:
            start = time.perf_counter()
            cloud = remove_table(
                depth_to_points(renderer.render(pose, intrinsics), intrinsics, pose)
            )
            times.append(1000.0 * (time.perf_counter() - start))
            points.append(len(cloud))
    return {
        "ms_per_view": round(float(np.median(times)), 2),
        "ms_per_view_max": round(float(np.max(times)), 2),
        "views": len(times),
        "width": width,
        "height": height,
        "points_per_view_median": float(np.median(points)),
    }


def bench_jobs(
    folder: Path, candidates: int, angles: int = 9, categories: tuple[str, ...] = CATEGORIES
) -> list[tuple]:
    """Simulator jobs (urdf, centres, quats_wxyz) of the bench objects: `candidates`
    annotated antipodal candidates each, as the annotate stage samples them."""
    from l2g.data.annotate import annotate_candidates

    jobs = []
    for obj in bench_objects(folder, categories):
        cand = annotate_candidates(
            obj["mesh"],
            n_candidates=candidates,
            n_angles=angles,
            rng=object_rng(BENCH_SEED, obj["id"] + "/candidates"),
        )
        jobs.append((obj["urdf"], cand["centres"], cand["quats_wxyz"]))
    return jobs


def bench_sim(
    workers: int,
    candidates: int = 1000,
    sample_size: int = 3000,
    agreement_check: bool = True,
    categories: tuple[str, ...] = CATEGORIES,
) -> dict:
    """Fast-mode throughput on one core and on `workers` processes, ms per trial kind, and
    the fast mode's agreement with the faithful one on a fixed stratified sample."""
    from l2g.data.sim.bench import agreement
    from l2g.data.sim.bench import bench_sim as timings

    with tempfile.TemporaryDirectory() as tmp:
        jobs = bench_jobs(Path(tmp), candidates, categories=categories)
        result = timings(jobs, workers=workers, mode="fast")
        out = {
            "trials": result["trials"],
            "trials_per_s_per_core": round(result["trials_per_s_per_core"], 1),
            "trials_per_s_all_workers": round(result["trials_per_s_all_workers"], 1),
            "workers": workers,
            "speedup": round(result["speedup"], 2),
            "ms_per_full_trial": round(result["ms_per_full_trial"], 2),
            "ms_per_start_collision": round(result["ms_per_start_collision"], 3),
            "ms_by_outcome": result["ms_by_outcome"],
            "count_by_outcome": result["count_by_outcome"],
        }
        if agreement_check:
            agree = agreement(jobs, sample_size=sample_size, seed=BENCH_SEED, workers=workers)
            out.update(
                {
                    "agreement_fast_vs_faithful": round(agree["agreement"], 4),
                    "agreement_fast_vs_faithful_population": round(
                        agree["agreement_population"], 4
                    ),
                    "agreement_reaching_close": round(agree["closing_stage"]["agreement"], 4),
                    "agreement_success_label": round(agree["success_label"], 4),
                    "agreement_per_class": {
                        k: v["agreement"] for k, v in agree["per_class"].items()
                    },
                    "agreement_sample": agree["sample"],
                    "confusion_fast_rows_faithful_cols": agree["confusion"],
                }
            )
    return out


def bench_annotate(
    workers: int, candidates: int = 1000, categories: tuple[str, ...] = CATEGORIES
) -> dict:
    """The annotate stage (l2g.pipeline.data.annotate_set) on the local pool and on Ray, on
    the same objects (one procedural training object per category, made by the objects
    stage): trials (labelled candidates) per second of the whole stage, sampling and the
    workers' start included, Ray's own start-up timed apart; and whether both backends
    wrote the same grasp files, byte for byte."""
    from l2g.config import AnnotateConfig, SyntheticObjectsConfig
    from l2g.data.dataset import read_npz
    from l2g.pipeline.data import annotate_set
    from l2g.pipeline.objects import build_synthetic
    from l2g.workers.pool import backend, use_backend
    from l2g.workers.ray_backend import connect

    objects = SyntheticObjectsConfig(categories=categories, train=1, val=0, test=0, seed=BENCH_SEED)
    cfg = AnnotateConfig(candidates=candidates)
    seconds, before = {}, backend()
    with tempfile.TemporaryDirectory() as tmp:
        made = Path(tmp) / "objects"
        build_synthetic(objects, made, workers, progress=False)
        try:
            for name in ("local", "ray"):
                shutil.copytree(made, Path(tmp) / name)
                use_backend(name)
                if name == "ray":
                    start = time.perf_counter()
                    connect(workers)
                    startup = time.perf_counter() - start
                start = time.perf_counter()
                annotate_set(cfg, Path(tmp) / name, workers, progress=False)
                seconds[name] = time.perf_counter() - start
        finally:
            use_backend(before)
        files = sorted((Path(tmp) / "local" / "grasps").glob("*.npz"))
        identical = bool(files) and all(
            f.read_bytes() == (Path(tmp) / "ray" / "grasps" / f.name).read_bytes() for f in files
        )
        trials = sum(len(read_npz(f, ("outcome",))["outcome"]) for f in files)
    local, ray = trials / seconds["local"], trials / seconds["ray"]
    return {
        "objects": len(files),
        "trials": trials,
        "workers": workers,
        "local_trials_per_s": round(local, 1),
        "ray_trials_per_s": round(ray, 1),
        "ray_vs_local": round(ray / local, 3),
        "ray_startup_s": round(startup, 2),
        "identical": identical,
    }


def bench_clouds(
    views: int = 5, categories: tuple[str, ...] = CATEGORIES, progress: bool = False
) -> list[np.ndarray]:
    """Raw 640 x 480 views (table removed, table frame, metres) of the bench objects: the
    clouds `bench_infer` times every model on. progress: a bar per object on stderr."""
    from tqdm import tqdm

    from l2g.data.render import Intrinsics, depth_to_points, remove_table

    intrinsics = Intrinsics.from_fov(640, 480, 45.0)
    clouds = []
    desc = f"bench clouds ({views} view{'s' * (views > 1)} an object)"
    bar = tqdm(total=len(categories), desc=desc, unit="object", disable=not progress)
    for renderer, poses in bench_views(views, categories):
        for pose in poses:
            depth = renderer.render(pose, intrinsics)
            clouds.append(remove_table(depth_to_points(depth, intrinsics, pose)))
        bar.update(1)
    bar.close()
    return clouds


FRESH = "fresh"  # the `weights` of a model timed with freshly initialised weights


def timed_as(result: dict) -> str:
    """How `bench_infer` timed a model (its result, or the "weights" and, for GPNet,
    "proposal_cap" of one): the checkpoint or "fresh weights", and GPNet's proposal budget."""
    text = "fresh weights, untrained" if result["weights"] == FRESH else result["weights"]
    if "proposal_cap" in result:
        cap = result["proposal_cap"]
        text += f"; at most {cap} proposals a cloud" if cap else "; every proposal"
    return text


def run_checkpoint(data_root: Path, model: str, seed: int) -> Path:
    """Where the train stage writes a main run's checkpoint: data/runs/<model>-<seed>/."""
    from l2g.pipeline.common import run_name

    return Path(data_root) / "runs" / run_name(model, seed) / "checkpoint.pt"


def bench_infer(
    models: dict[str, Path | None],
    config: Config,
    views: int = 5,
    warmup: int = 3,
    device: str = "cpu",
    fresh_proposal_cap: int | None = None,
    progress: bool = False,
) -> dict[str, dict]:
    """Inference time per shape, raw cloud to filtered grasps (l2g.evaluation.evaluate.Predictor),
    of each model on the same bench clouds in one process, after `warmup` untimed runs.

    models: name -> checkpoint path, or None for the profile's network freshly initialised
    (torch seed 0). A trained GPNet scores every proposal its algorithm forms (as the timing
    stage); a fresh one scores at most `fresh_proposal_cap` a cloud (None: the profile's
    evaluate.proposal_cap; 0: every one): its untrained antipodal head passes nearly all of
    the ~10^5 proposals a cloud on to the grasp classifier, where a trained one drops most.
    Every checkpoint is loaded before the clouds are rendered, so that a bad one fails at
    once. progress: on stderr, a line per model saying how it is timed (`timed_as`), then bars
    per model and cloud.

    Returns {name: {"weights": checkpoint path or FRESH, "median_ms", "min_ms", "max_ms",
    "points", "clouds", "warmup"}}, GPNet's also "proposal_cap" (0: every proposal),
    "proposals_mean" and "scored_mean" (formed and scored a cloud); points: the cloud size
    the model sees.
    """
    import torch

    from l2g.config import MODELS
    from l2g.device import denormals_flushed, resolve_device
    from l2g.evaluation.evaluate import Predictor
    from l2g.training.build import build_model
    from l2g.training.checkpoints import model_from_checkpoint

    dev = resolve_device(device)
    fresh_cap = config.evaluate.proposal_cap if fresh_proposal_cap is None else fresh_proposal_cap
    timed = []  # (name, {"weights", GPNet's "proposal_cap"}, predictor)
    for name, checkpoint in models.items():
        if checkpoint is None:
            torch.manual_seed(0)
            net, model_cfg, cap = build_model(name, config.model), config.model, fresh_cap
        else:
            net, model_cfg, _ = model_from_checkpoint(checkpoint, name, dev)
            cap = 0
        predictor = Predictor.of(net, model_cfg, config.evaluate, dev, proposal_cap=cap)
        how = {"weights": FRESH if checkpoint is None else str(checkpoint)}
        if MODELS[name][0] == "gpnet":
            how["proposal_cap"] = cap
        timed.append((name, how, predictor))
        if progress:
            print(f"{name}: {timed_as(how)}", file=sys.stderr)
    clouds = bench_clouds(views, progress=progress)
    with denormals_flushed():  # after the ray casting: Embree crashes in this mode
        return {
            name: _time_model(predictor, how, clouds, warmup, name, progress)
            for name, how, predictor in timed
        }


def _time_model(
    predictor: Predictor, how: dict, clouds: list[np.ndarray], warmup: int, name: str,
    progress: bool,
) -> dict:  # fmt: skip
    """One model's `bench_infer` result: `how` it is timed, and its times on `clouds`."""
    from tqdm import tqdm

    label = f"{name} ({'fresh weights' if how['weights'] == FRESH else 'trained'})"
    bar = tqdm(total=warmup + len(clouds), desc=label, unit="cloud", disable=not progress)
    for _ in range(warmup):
        predictor(clouds[0], np.random.default_rng(0))
        bar.update(1)
    preds = []
    for i, cloud in enumerate(clouds):
        preds.append(predictor(cloud, np.random.default_rng(i)))
        bar.set_postfix(ms=f"{1000 * preds[-1].seconds:.0f}")
        bar.update(1)
    bar.close()
    ms = np.array([1000 * p.seconds for p in preds])
    result = {
        "weights": how["weights"],
        "median_ms": float(np.median(ms)),
        "min_ms": float(ms.min()),
        "max_ms": float(ms.max()),
        "points": predictor.points,
        "clouds": len(clouds),
        "warmup": warmup,
    }
    if "proposal_cap" in how:
        result["proposal_cap"] = how["proposal_cap"]
        result["proposals_mean"] = float(np.mean([p.proposals for p in preds]))
        result["scored_mean"] = float(np.mean([p.proposals - p.capped for p in preds]))
    return result


def bench_step(
    config: Config,
    models: list[str],
    data_root: Path,
    steps: int = 20,
    warmup: int = 3,
    top: int = 12,
    progress: bool = False,
) -> dict[str, dict]:
    """Where a training step's time goes: each model's step on the profile's training views
    (its batch size, its cloud), split into batching, forward, backward and optimiser (mean
    ms over `steps` after `warmup`), the forward time of each of the network's top-level
    parts (module hooks), and the `top` operators by self CPU time under torch.profiler over
    as many further steps.

    The DeCo models start from the pretrain stage's weights when they exist (else fresh,
    said in "weights"); what training computes once per view (the frozen encoder's
    features, PointNet++'s sampling and grouping indices, GPNet's proposals) is computed
    before the timed steps, as the train stage does.
    """
    from l2g.device import denormals_flushed

    with denormals_flushed():
        return {
            name: _StepBench(config, name, data_root, progress).run(steps, warmup, top)
            for name in models
        }


class _StepBench:
    """One model's training step, set up as the train stage sets it up, timed by phase."""

    PHASES = ("batch", "forward", "backward", "optimiser")

    def __init__(self, config: Config, name: str, data_root: Path, progress: bool) -> None:
        import torch

        from l2g.config import MODELS
        from l2g.device import resolve_device
        from l2g.paths import pretrained_path
        from l2g.training.build import build_model, frozen_encoder, load_pretrained_encoder
        from l2g.training.examples import batch_schedule, load_examples
        from l2g.training.precompute import (
            precompute_features,
            precompute_gpnet,
            precompute_indices,
        )
        from l2g.training.train import L2GNet

        self.name, self.progress, self.tc = name, progress, config.train
        self.config, self.device = config, resolve_device(config.train.device)
        torch.manual_seed(0)
        self.net = net = build_model(name, config.model)
        self.weights = "fresh"
        if MODELS[name][2] == "pretrained" and pretrained_path(data_root).is_file():
            load_pretrained_encoder(net, pretrained_path(data_root), config.model)
            self.weights = str(pretrained_path(data_root))
        is_l2g = isinstance(net, L2GNet)
        objects, _ = load_examples(
            Path(data_root) / "synthetic", "train", config.model.points, 0,
            config.train.visible_radius, not is_l2g,
        )  # fmt: skip
        examples = [ex for views in objects for ex in views]
        if progress:
            print(f"{name}: precomputing {len(examples)} training views", file=sys.stderr)
        if frozen_encoder(name, config.model):  # what training computes once, not timed
            net.encoder.requires_grad_(False)
            precompute_features(net, examples, self.device)
        else:
            precompute_indices(net, examples)
        if not is_l2g:
            precompute_gpnet(examples, net.cfg, 0)
        net.to(self.device).train()
        self.optimiser = torch.optim.Adam(
            [p for p in net.parameters() if p.requires_grad],
            lr=self.tc.lr,
            weight_decay=self.tc.weight_decay,
        )
        self.batches = batch_schedule(objects, self.tc.batch_size, 0, 0)
        self.phases = dict.fromkeys(self.PHASES, 0.0)
        self.parts: dict[str, float] = {}
        self._starts: dict[str, float] = {}

    def _now(self) -> float:
        """The clock, after the device has finished what was queued (CUDA runs async)."""
        if self.device.type == "cuda":
            import torch

            torch.cuda.synchronize(self.device)
        return time.perf_counter()

    def step(self, i: int, timed: bool) -> None:
        from l2g.device import flush_denormals_
        from l2g.training.examples import make_batch
        from l2g.training.train import _step_metrics

        rng = np.random.default_rng([0, i, 0xC1A55])
        t0 = self._now()
        batch = make_batch(self.net, next(self.batches), self.tc, rng, self.device)
        t1 = self._now()
        loss, _ = _step_metrics(self.net, batch, self.tc)
        t2 = self._now()
        self.optimiser.zero_grad(set_to_none=True)
        loss.backward()
        t3 = self._now()
        self.optimiser.step()
        flush_denormals_(self.net)
        t4 = self._now()
        if timed:
            for key, dt in zip(self.PHASES, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
                self.phases[key] += dt

    def _hook_parts(self) -> list:
        def before(part: str):
            return lambda _m, _i: self._starts.__setitem__(part, self._now())

        def after(part: str):
            def add(_m, _i, _o) -> None:
                elapsed = self._now() - self._starts[part]
                self.parts[part] = self.parts.get(part, 0.0) + elapsed

            return add

        hooks = []
        for part, module in self.net.named_children():
            hooks.append(module.register_forward_pre_hook(before(part)))
            hooks.append(module.register_forward_hook(after(part)))
        return hooks

    def run(self, steps: int, warmup: int, top: int) -> dict:
        import torch
        from torch.profiler import ProfilerActivity, profile

        for i in range(warmup):
            self.step(i, False)
        hooks = self._hook_parts()
        for i in range(warmup, warmup + steps):
            self.step(i, True)
            if self.progress:
                print(f"\r{self.name}: step {i + 1 - warmup}/{steps}", end="", file=sys.stderr)
        for hook in hooks:
            hook.remove()
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for i in range(warmup + steps, warmup + 2 * steps):
                self.step(i, False)
        if self.progress:
            print(file=sys.stderr)
        ops = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)
        total_us = sum(e.self_cpu_time_total for e in ops) or 1.0
        ms = {k: 1000 * v / steps for k, v in self.phases.items()}
        parts = sorted(self.parts.items(), key=lambda kv: -kv[1])
        return {
            "weights": self.weights,
            "batch_size": self.tc.batch_size,
            "points": self.config.model.points,
            "threads": torch.get_num_threads(),
            "device": str(self.device),
            "steps": steps,
            "step_ms": sum(ms.values()),
            "phases_ms": ms,
            "forward_parts_ms": {k: 1000 * v / steps for k, v in parts},
            "top_ops": [
                {
                    "op": e.key,
                    "self_share": e.self_cpu_time_total / total_us,
                    "self_ms_per_step": e.self_cpu_time_total / 1000 / steps,
                    "calls_per_step": e.count / steps,
                }
                for e in ops[:top]
            ],
        }
