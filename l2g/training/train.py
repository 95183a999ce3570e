"""One training loop for the models (L2G and GPNet, on PointNet++ or DeCo): its schedule, resume and
MLflow; the examples and batches it draws are l2g/training/examples.py's, what it computes once per
view l2g/training/precompute.py's, the networks l2g/training/build.py's, the checkpoints
l2g/training/checkpoints.py's.

Examples. Each training example is one rendered view of a training object (REFERENCE.md,
"L2G details (code)"): the view's points cleaned (table removed, cropped) and resampled to a
fixed size N (`l2g.data.dataset.model_cloud`, the same cloud for a view every time), then the
ground truth from the object's annotated candidates:
- a contact is visible when a cloud point lies within `train.visible_radius` (3.5 mm);
- regression targets: the positive grasps in each contact order whose first contact is
  visible (both orders when both are), with the pitch cosine relative to that order
  (`l2g.grasp.ordered_to_canonical_cos`; the network predicts it so, see l2g_net);
- sampling targets: the cloud points within 3.5 mm of a visible contact of a positive grasp;
- classifier grasps: every candidate in each order with a visible first contact, labelled by
  the simulator; each step draws `classifier_grasps` of them (1000) with a
  `classifier_positive` share (30%) positive, with replacement where a view has too few.
A view without a visible positive contact has nothing to learn from and is left out (counted
in the training report). Everything is normalised to the authors' frame before the network.

Schedule. One "epoch" is one random view of every training object, in random order; batches
run across epoch boundaries. The permutation of epoch e, the views it picks and the
classifier draws of step s come from generators seeded by (seed, e) and (seed, s), so a run
resumed from a checkpoint continues exactly as if never stopped. Adam (lr 1e-4, weight decay
1e-4) with the lr halved every `lr_halve_every` steps; the projection temperature t has its
own learning rate `t_lr` (constant), so that sigma reaches its floor inside a short CPU run.

GPNet (`l2g.models.gpnet`) trains on the same views: each view's classifier grasps are given
to their nearest cloud points and its proposals formed and labelled once (its training cells
drawn from the view's seed), and each step draws `model.gpnet.train_proposals` of them (the
authors' strata) and `grasp_samples` of the assigned grasps with generators seeded by
(seed, step), as the classifier draws.

Encoders (`l2g.config.MODELS`). l2g uses PointNet++; l2g_deco the DeCo encoder initialised from
the pretrain_deco stage's weights, l2g_deco_scratch an untrained DeCo (the control). With
model.deco.finetune false the DeCo encoder is frozen: its features of every (fixed) training
and validation cloud are computed once and the heads train on them.

Checkpoints. Every `checkpoint_every` steps and at the end, written atomically to
<run_dir>/checkpoint.pt: weights, optimiser, step, history, the open metric window, the model
config and the hash of everything that shapes the run; the same bytes on a rerun of the same
run (the MLflow run id and the training time go to <run_dir>.run.json beside it). A run finding
a checkpoint with the same hash resumes from it; a different hash starts over. Loaded with
torch.load(weights_only=True).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from l2g import distributed
from l2g.config import MODELS, Config, TrainConfig
from l2g.device import flush_denormals_, flushing_denormals, resolve_device
from l2g.distributed import Ranks
from l2g.io import source_hash, write_json
from l2g.models.gpnet import GPNet, gpnet_loss
from l2g.models.l2g_net import L2GNet
from l2g.tracking.tracker import MetricWindow, ended
from l2g.training.build import build_model, frozen_encoder, load_pretrained_encoder, uses_deco
from l2g.training.checkpoints import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    CheckpointError,
    check_step,
    load_checkpoint,
    save_checkpoint,
)
from l2g.training.diagnostics import pose_diagnostics, training_report
from l2g.training.examples import ViewExample, batch_schedule, load_examples, make_batch
from l2g.training.losses import l2g_loss
from l2g.training.precompute import (
    cached,
    precompute_features,
    precompute_gpnet,
    precompute_indices,
    state_digest,
)

# The source the trained runs depend on (run_hash; dvc.yaml's train deps list the same model
# files): the models the loop trains (encoders.py and GPNet's config check a DeCoConfig).
MODEL_CODE = (
    "models/geometry.py",
    "models/pointnet2.py",
    "models/l2g_net.py",
    "models/encoders.py",
    "models/gpnet.py",
    "models/gpnet_proposals.py",
    "models/gpnet_targets.py",
    "models/deco.py",
)
DECO_CODE = ("training/pretrain.py",)  # the +DeCo models' too (dvc.yaml: train_deco)
TRAIN_CODE = (
    "training/train.py",
    "training/diagnostics.py",
    "training/examples.py",
    "training/precompute.py",
    "training/build.py",
    "training/checkpoints.py",
    "device.py",
    "distributed.py",
    "training/losses.py",
    "data/dataset.py",
    *MODEL_CODE,
    "data/render.py",
    "grasp.py",
)


def train_code(name: str) -> tuple[str, ...]:
    """The l2g/ files a model's training run depends on."""
    return TRAIN_CODE + (DECO_CODE if uses_deco(name) else ())


# ------------------------------------------------------------------ precomputation cache
# What is computed once per training view and depends only on the view and a few settings
# (the encoder's sampling indices, a frozen encoder's features, GPNet's labelled proposals)
# is the same in every run that sees the view: the main runs, the study runs, every seed of
# a fixed resampling. It is kept under data/cache/, one file per kind and settings, keyed per
# view by a digest of the arrays it is computed from, so that a run on a subset (a training
# fraction) finds its views and a changed view is recomputed. Deleting the folder is safe.


def run_hash(name: str, seed: int, cfg: Config, pretrained_hash: str | None = None) -> str:
    """What shapes a training run: model, seed, model and train sections, the data, the
    training code and the pretrained weights' hash (a resumed run must be the run the current
    code would make)."""
    from l2g.tracking.tracker import params_hash

    train = dataclasses.asdict(cfg.train)
    for key in ("models", "seeds", "device", "log_every", "checkpoint_every"):
        train.pop(key)
    return params_hash(
        {
            "name": name,
            "seed": seed,
            "code": source_hash(*train_code(name)),
            "pretrained": pretrained_hash,
            "model": dataclasses.asdict(cfg.model),
            "train": train,
            "data": [dataclasses.asdict(cfg.objects.synthetic), dataclasses.asdict(cfg.render)]
            + [dataclasses.asdict(cfg.annotate)],
        }
    )


# --------------------------------------------------------------------------- the loop


def _classifier_stats(logits: Tensor, labels: Tensor, ranks: Ranks | None) -> dict[str, float]:
    pred = logits > 0
    labels = labels.bool()
    positives = labels.sum().item()
    recall = (pred & labels).sum().item() / positives if positives else np.nan
    recall = torch.tensor(recall, dtype=torch.float64)  # exact: a Python float is a double
    return {
        "cls_acc": (pred == labels).float().mean().item(),
        "cls_recall": distributed.rank_part(recall, positives, ranks).item(),
    }


def _step_metrics(
    net: L2GNet | GPNet, batch: dict[str, Any], cfg: TrainConfig, run: _Run | None = None
) -> tuple[Tensor, dict[str, float]]:
    """The loss and logged values of a batch; of a training step `run`'s, on its ranks."""
    ranks, forward = (run.ranks, run.step_net) if run else (None, distributed.TrainingPass(net))
    if isinstance(net, GPNet):
        out = forward(batch["cloud"], batch["gpnet"], batch["indices"], batch["encoded"])
        loss, parts = gpnet_loss(out, batch["gpnet"], net.cfg.angle_weight, ranks)
        return loss, {"loss": loss.item(), **{k: v.item() for k, v in parts.items()}}
    out = forward(
        batch["cloud"],
        batch["cls_c1"],
        batch["cls_c2"],
        batch["cls_cos"],
        batch["indices"],
        batch["cls_neighbours"],
        classify_predictions=cfg.predicted_weight > 0,
        encoded=batch["encoded"],
        contacts=batch.get("contacts"),
    )
    loss, parts = l2g_loss(
        out,
        batch,
        beta=cfg.predicted_weight,
        label_distance=cfg.predicted_distance,
        label_angle=float(np.deg2rad(cfg.predicted_angle_deg)),
        label_share=cfg.predicted_share or None,
        projection=net.uses_projection_loss,
        ranks=ranks,
    )
    values = {"loss": loss.item(), **{k: v.item() for k, v in parts.items()}}
    values.update(_classifier_stats(out["cls_logits"].detach(), batch["cls_labels"], ranks))
    values["t"] = net.projection.t.item()
    return loss, values


@torch.no_grad()
def validate(
    net: L2GNet, objects: Sequence[Sequence[ViewExample]], cfg: TrainConfig, device: torch.device
) -> dict[str, float]:
    """Mean losses and classifier statistics over every validation view (fixed draws)."""
    examples = [ex for views in objects for ex in views]
    if not examples:
        return {}
    net.eval()
    rng = np.random.default_rng(0)
    sums: dict[str, float] = {}
    counts: dict[str, int] = {}
    for i in range(0, len(examples), cfg.batch_size):
        chunk = examples[i : i + cfg.batch_size]
        _, values = _step_metrics(net, make_batch(net, chunk, cfg, rng, device), cfg)
        for k, v in values.items():
            if np.isfinite(v):
                sums[k] = sums.get(k, 0.0) + v * len(chunk)
                counts[k] = counts.get(k, 0) + len(chunk)
    net.train()
    return {f"val_{k}": sums[k] / counts[k] for k in sums if k != "t"}


@dataclass
class TrainResult:
    checkpoint: Path
    report: dict[str, Any]
    history: list[dict[str, float]]
    run_id: str | None


def _precompute(
    net: torch.nn.Module,
    all_examples: list[ViewExample],
    frozen: bool,
    encoder_digest: str | None,
    cache: Path | None,
    seed: int,
    device: torch.device,
) -> tuple[float, float]:
    """What the run computes once per view, from the cache where it is there: a frozen
    encoder's features or PointNet++'s sampling and grouping indices, and GPNet's labelled
    proposals. Returns (feature seconds, proposal seconds)."""
    is_l2g = isinstance(net, L2GNet)
    feature_tick = time.perf_counter()
    if frozen:
        feature_code = source_hash("models/deco.py", *DECO_CODE, "models/encoders.py")
        cached(
            all_examples,
            "encoded",
            cache,
            {"encoder": encoder_digest, "code": feature_code},
            lambda todo: precompute_features(net, todo, device),
        )
    else:
        cached(
            all_examples,
            "indices",
            cache,
            {"encoder": dataclasses.asdict(net.cfg.encoder), "code": source_hash(*MODEL_CODE)},
            lambda todo: precompute_indices(net, todo),
        )
    feature_seconds = time.perf_counter() - feature_tick if frozen else 0.0
    proposal_seconds = 0.0
    if not is_l2g:
        proposal_tick = time.perf_counter()
        gpnet_settings = {k: v for k, v in dataclasses.asdict(net.cfg).items() if k != "encoder"}
        cached(
            all_examples,
            "gpnet",
            cache,
            {
                "gpnet": gpnet_settings,
                "seed": seed,
                "code": source_hash(
                    "models/gpnet.py",
                    "models/gpnet_proposals.py",
                    "models/gpnet_targets.py",
                    "models/geometry.py",
                ),
            },
            lambda todo: precompute_gpnet(todo, net.cfg, seed),
            lambda ex: (ex.box, ex.cls_c1, ex.cls_c2, ex.cls_cos, ex.cls_label, ex.cls_candidate),
        )
        proposal_seconds = time.perf_counter() - proposal_tick
    return feature_seconds, proposal_seconds


def _optimiser(net: torch.nn.Module, tc: TrainConfig) -> torch.optim.Adam:
    """Adam over the trainable weights at train.lr, L2G's projection temperature at its own
    train.t_lr."""
    others = [p for n, p in net.named_parameters() if n != "projection.t" and p.requires_grad]
    groups = [{"params": others, "lr": tc.lr}]
    if isinstance(net, L2GNet):  # the projection temperature's own learning rate
        groups.append({"params": [net.projection.t], "lr": tc.t_lr})
    return torch.optim.Adam(groups, weight_decay=tc.weight_decay)


@dataclass
class _Run:
    """A training run as its checkpoint holds it and as each step updates it."""

    name: str
    seed: int
    cfg: Config
    key: str  # run_hash: a checkpoint of another key is another run
    path: Path  # <run_dir>/checkpoint.pt
    net: torch.nn.Module
    optimiser: torch.optim.Optimizer
    step: int = 0
    history: list[dict[str, float]] = dataclasses.field(default_factory=list)
    run_id: str | None = None  # MLflow's
    seconds: float = 0.0  # training time, summed over resumes
    window: MetricWindow = dataclasses.field(default_factory=MetricWindow)
    ranks: Ranks = Ranks()  # the data-parallel processes (l2g/distributed.py)
    step_net: torch.nn.Module | None = None  # runs net.forward_train (DDP over it: several)
    val_root: Path | None = None  # the validation objects' set (`pose_diagnostics`)

    def save(self) -> None:
        save_checkpoint(
            self.path,
            {
                "format": CHECKPOINT_FORMAT,
                "version": CHECKPOINT_VERSION,
                "model": self.name,
                "model_config": json.loads(json.dumps(dataclasses.asdict(self.cfg.model))),
                "run_hash": self.key,
                "seed": self.seed,
                "step": self.step,
                "state_dict": self.net.state_dict(),
                "optimiser": self.optimiser.state_dict(),
                "history": self.history,
                "window": self.window.state(),  # a window open at a checkpoint goes on after it
            },
        )
        side = {"run_hash": self.key, "step": self.step, "mlflow_run_id": self.run_id}
        write_json(self.sidecar, {**side, "seconds": self.seconds})

    @property
    def sidecar(self) -> Path:
        """What a checkpoint must not hold to be the same bytes on a rerun (the MLflow run
        id, the training time): <run_dir>.run.json, beside the run's folder (DVC's output)."""
        return self.path.parent.with_name(self.path.parent.name + ".run.json")

    def resume(self) -> None:
        """Continue from the checkpoint at `path` when it belongs to this run (its hash is
        `key`): weights, optimiser, step, history, MLflow run, time and the open metric
        window; else (none, another run's, unusable) start fresh."""
        if not self.path.exists():
            return
        try:
            payload = load_checkpoint(self.path, self.name)
        except CheckpointError:
            return
        if payload.get("run_hash") != self.key:
            return
        self.net.load_state_dict(payload["state_dict"])
        self.optimiser.load_state_dict(payload["optimiser"])
        self.step, self.history = payload["step"], payload["history"]
        self.window = MetricWindow.from_state(payload.get("window", {}))
        try:
            side = json.loads(self.sidecar.read_text())
        except (OSError, ValueError):
            side = {}
        if side.get("run_hash") == self.key and side.get("step") == self.step:
            self.run_id, self.seconds = side.get("mlflow_run_id"), float(side.get("seconds", 0))


def _network(
    name: str, seed: int, cfg: Config, pretrained: Path | None
) -> tuple[L2GNet | GPNet, dict[str, Any] | None, bool, str | None]:
    """The untrained network of `name` at `seed` (the pretrained DeCo encoder loaded where
    the model starts from it), the pretrained weights' metadata, whether the encoder is
    frozen, and a frozen encoder's digest (for the feature cache)."""
    torch.manual_seed(seed)
    net = build_model(name, cfg.model)
    pretrained_meta = None
    if MODELS[name][2] == "pretrained":
        if pretrained is None:
            raise ValueError(f"model {name} starts from pretrained DeCo weights: pass pretrained=")
        pretrained_meta = load_pretrained_encoder(net, Path(pretrained), cfg.model)
    frozen = frozen_encoder(name, cfg.model)
    if frozen:
        net.encoder.requires_grad_(False)
    return net, pretrained_meta, frozen, state_digest(net.encoder) if frozen else None


def _run_tags(run: _Run, experiment: str, frozen: bool, tags: dict[str, Any] | None) -> dict:
    """The MLflow tags of a training run."""
    tc, l2g_cfg, is_l2g = run.cfg.train, run.cfg.model.l2g, isinstance(run.net, L2GNet)
    return {
        "stage": "train",
        "study": experiment,
        "model": run.name,
        "encoder": MODELS[run.name][1],
        "encoder_init": MODELS[run.name][2],
        "encoder_frozen": frozen,
        "variant": l2g_cfg.variant if is_l2g else "full",
        "seed": run.seed,
        "fraction": tc.fraction,
        "steps": tc.steps,
        **({"m": l2g_cfg.m, "nn": l2g_cfg.nn} if is_l2g else {}),
        "params_hash": run.key,
        "profile": run.cfg.profile,
        **(tags or {}),
    }


def _optimise(run: _Run, batch: dict[str, Any]) -> None:
    """One optimiser step on `batch` at the schedule's lr; its values into the window."""
    tc = run.cfg.train
    tick = time.perf_counter()
    run.optimiser.param_groups[0]["lr"] = tc.lr * 0.5 ** (run.step // tc.lr_halve_every)
    loss, values = _step_metrics(run.net, batch, tc, run)
    run.optimiser.zero_grad(set_to_none=True)
    loss.backward()
    run.optimiser.step()
    flush_denormals_(run.net)
    run.seconds += time.perf_counter() - tick
    values, run.step = distributed.mean_over_ranks(values, run.ranks), run.step + 1
    check_step(f"{run.name}-{run.seed}", run.step, values["loss"], run.net, tc.lr)  # diverged?
    run.window.add(values)  # the batch's values, the same on every rank


def _log(run: _Run, val_objs: list, device: torch.device, tracker: Any | None) -> dict:
    """The window's means as a history row (with sigma, lr and, at a checkpoint, the
    validation metrics), logged to MLflow at the step."""
    tc = run.cfg.train
    row = run.window.flush()
    if isinstance(run.net, L2GNet):
        row["sigma"] = float(run.net.projection.sigma().item())
    row["lr"] = run.optimiser.param_groups[0]["lr"]
    row["step"] = run.step
    if (run.step % tc.checkpoint_every == 0 or run.step == tc.steps) and run.ranks.main:
        row.update(validate(run.net, val_objs, tc, device))
        row.update(pose_diagnostics(run.net, val_objs, run.val_root, device))
    run.history.append(row)
    if tracker is not None:
        tracker.log_metrics(run.run_id, {k: v for k, v in row.items() if k != "step"}, run.step)
    return row


def _loop(
    run: _Run,
    train_objs: list,
    val_objs: list,
    device: torch.device,
    tracker: Any | None,
    progress: bool,
    on_checkpoint: Callable[[int, float, torch.nn.Module], None] | None,
) -> None:
    """The steps from run.step to train.steps: a batch (seeded by the step; of several
    ranks, this rank's part of it), an optimiser step, a history row every log_every steps,
    a checkpoint every checkpoint_every (by rank 0)."""
    from tqdm import tqdm

    tc = run.cfg.train
    run.net.train()
    batches = batch_schedule(train_objs, tc.batch_size, run.seed, run.step)
    quiet = not progress or not run.ranks.main
    bar = tqdm(total=tc.steps, initial=run.step, disable=quiet, desc=f"train {run.name}")
    while run.step < tc.steps:
        rng = np.random.default_rng([run.seed, run.step, 0xC1A55])
        part = distributed.local_part(tc.batch_size, run.ranks)
        _optimise(run, make_batch(run.net, next(batches), tc, rng, device, part))
        done = run.step
        if done % tc.log_every == 0 or done == tc.steps:
            bar.set_postfix(loss=f"{_log(run, val_objs, device, tracker)['loss']:.3f}")
        if (done % tc.checkpoint_every == 0 or done == tc.steps) and run.ranks.main:
            run.save()
            if on_checkpoint is not None:
                on_checkpoint(done, run.seconds, run.net)
                run.net.train()
        bar.update(1)
    bar.close()


@flushing_denormals
def train(
    cfg: Config,
    name: str,
    seed: int,
    data_root: Path,
    run_dir: Path,
    tracker: Any | None = None,
    tags: dict[str, Any] | None = None,
    progress: bool = True,
    pretrained: Path | None = None,
    experiment: str = "main",
    label: str | None = None,
    cache: Path | None = None,
    on_checkpoint: Callable[[int, float, torch.nn.Module], None] | None = None,
) -> TrainResult:
    """Train model `name` with `seed` on the synthetic set's train split (train.fraction of
    its objects; validation on its val split), resuming from run_dir/checkpoint.pt when it
    belongs to the same run. pretrained: the pretrain_deco stage's weights, needed by the
    models that start from them. experiment, label, tags: the MLflow experiment, run name
    (train-<label>) and extra tags; the run ends FINISHED, FAILED or KILLED
    (`l2g.tracking.tracker.ended`). cache: the folder of the per-view precomputation cache (None:
    none). on_checkpoint(step, training seconds, net): called after each checkpoint is written
    (the budget study evaluates the network there; it must leave the network's weights as they
    are, and training resumes in train mode). Under torchrun each rank trains on its part of
    each batch (l2g/distributed.py); only rank 0 logs, checkpoints and calls on_checkpoint."""
    tc, ranks = cfg.train, distributed.current()
    tracker, on_checkpoint = (tracker, on_checkpoint) if ranks.main else (None, None)
    device = resolve_device(tc.device)
    run_dir.mkdir(parents=True, exist_ok=True)
    root = Path(data_root) / "synthetic"

    net, pretrained_meta, frozen, encoder_digest = _network(name, seed, cfg, pretrained)
    key = run_hash(name, seed, cfg, pretrained_meta["hash"] if pretrained_meta else None)
    run = _Run(name, seed, cfg, key, run_dir / "checkpoint.pt", net, _optimiser(net, tc))
    run.resume()
    net.to(device)
    run.ranks, run.step_net = ranks, distributed.data_parallel(net, ranks)
    run.val_root = root

    boxes, radius = not isinstance(net, L2GNet), tc.visible_radius
    train_objs, dropped = load_examples(
        root, "train", cfg.model.points, seed, radius, boxes, tc.fraction, tc.data_seed
    )
    val_objs, val_dropped = load_examples(root, "val", cfg.model.points, seed, radius, boxes)
    if not train_objs:
        raise ValueError(f"{root}: no training view has a visible positive grasp")
    all_examples = [ex for views in train_objs + val_objs for ex in views]
    with distributed.main_first(ranks):  # rank 0 fills the cache, the others read it
        feature_seconds, proposal_seconds = _precompute(
            net, all_examples, frozen, encoder_digest, cache, seed, device
        )

    if tracker is not None:
        run.run_id = tracker.start(
            experiment,
            f"train-{label or f'{name}-{seed}'}",
            _run_tags(run, experiment, frozen, tags),
            {"model": dataclasses.asdict(cfg.model), "train": dataclasses.asdict(tc)},
            run_id=run.run_id,
        )
    with ended(tracker, run.run_id):
        _loop(run, train_objs, val_objs, device, tracker, progress, on_checkpoint)
        report = training_report(
            name, seed, cfg, run.history, run.seconds, train_objs, dropped, val_dropped
        )
        report["device"] = str(device)
        if ranks.parallel:
            report["processes"] = ranks.world
        report["fraction"] = tc.fraction
        if isinstance(net, L2GNet):
            l2g_cfg = cfg.model.l2g
            report.update(variant=l2g_cfg.variant, m=l2g_cfg.m, nn=l2g_cfg.nn)
        report["encoder"] = {
            "kind": MODELS[name][1],
            "init": MODELS[name][2],
            "frozen": frozen,
            "feature_seconds": round(feature_seconds, 1),
            "proposal_seconds": round(proposal_seconds, 1),
            **({"pretrained": pretrained_meta["metrics"]} if pretrained_meta else {}),
        }
        if tracker is not None:
            tracker.log_artifact(run.run_id, run.path, "checkpoint")
    return TrainResult(run.path, report, run.history, run.run_id)
