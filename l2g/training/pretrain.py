"""DeCo's self-supervised pretext tasks (REFERENCE.md, "DeCo encoder (code)"), on full-object
clouds normalised to the unit sphere.

- Denoising, for the local branch: Gaussian noise (std 0.02 per coordinate) added to the
  points; a linear head on the local features predicts each point's displacement back; the
  loss is the mean squared distance to the clean points. Its reference is the noise's own
  error (3 * 0.02^2 per point): the branch learns when it falls below that.
- Corpus (`corpus_clouds`): full-object clouds sampled on procedural shapes, half from the
  8 categories' generators with their training parameter ranges (so never a test object:
  the test objects' held-out band is not drawn) and half from shapes outside them (tori,
  cones, capsules, ellipsoids, convex hulls of random points), each seeded by its index.
- Contrast, for the global branch: 4 augmented views of each shape (a local patch dropped, a
  rotation about the up axis, a scale in [0.8, 1.25], jitter 0.01), a projection head on
  the global code, and the supervised-contrastive (SimCLR-style, several positives) loss with
  the shape as label; `view_match_accuracy` is the share of views whose nearest other view
  is of the same shape (chance: 3 / (4 S - 1) for S shapes).

Frame (a deviation, README): the paper pretrains on ShapeNetPart in the unit sphere and then
fine-tunes. Here the corpus shapes rest on the table origin as the scene objects do and are
scaled by NORMALISE, the frame the downstream networks see, so that a frozen encoder's
features transfer without a change of scale; the noise is 0.02 in those units.

`pretrain` is the pretrain_deco stage: the corpus, `steps` optimiser steps on batches of
`batch_size` shapes, and the pretext metrics on held-out corpus shapes before and after
(MLflow experiment "main", stage pretrain_deco); `load_pretrained` reads its weights back.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from l2g.config import ModelConfig
from l2g.models.deco import DeCoConfig, DeCoEncoder
from l2g.models.geometry import NORMALISE
from l2g.tracking.tracker import MetricWindow, ended

PRETRAINED_FORMAT = "l2g-exp-deco-pretrained"
PRETRAINED_VERSION = 1

NOISE_STD = 0.02
VIEWS = 4
PATCH_SHARE = 0.1  # share of the points dropped around a random point
SCALE_RANGE = (0.8, 1.25)
JITTER = 0.01
TEMPERATURE = 0.1


OTHER_KINDS = ("torus", "cone", "capsule", "ellipsoid", "hull")


def _other_shape(kind: str, rng: np.random.Generator):
    import trimesh

    size = rng.uniform(0.03, 0.1, size=3)  # m, as the objects of the 8 categories
    if kind == "torus":
        major = size[0]
        return trimesh.creation.torus(major, major * rng.uniform(0.15, 0.5))
    if kind == "cone":
        return trimesh.creation.cone(size[0], 2 * size[1])
    if kind == "capsule":
        return trimesh.creation.capsule(height=2 * size[0], radius=size[1] / 2)
    if kind == "ellipsoid":
        mesh = trimesh.creation.icosphere(subdivisions=3)
        mesh.apply_scale(size)
        return mesh
    return trimesh.convex.convex_hull(rng.uniform(-1, 1, size=(int(rng.integers(8, 24)), 3)) * size)


def corpus_clouds(
    n_shapes: int, points: int, seed: int, first: int = 0
) -> tuple[np.ndarray, list[str]]:
    """(clouds (n_shapes, points, 3) float32 in metres, kinds): shapes first .. first +
    n_shapes - 1 of the pretraining corpus of the module docstring, each resting on the
    origin (centred in x, y, lowest point at z = 0); shape i depends only on (seed, i)."""
    import trimesh

    from l2g.data.objects.procedural import CATEGORIES, generate

    clouds, kinds = np.zeros((n_shapes, points, 3), np.float32), []
    for i in range(n_shapes):
        rng = np.random.default_rng(np.random.SeedSequence((seed, first + i)))
        if rng.random() < 0.5:
            kind = str(rng.choice(CATEGORIES))
            mesh = generate(kind, rng, split="train").mesh
        else:
            kind = str(rng.choice(OTHER_KINDS))
            mesh = _other_shape(kind, rng)
            low, high = mesh.bounds
            mesh.apply_translation([-(low[0] + high[0]) / 2, -(low[1] + high[1]) / 2, -low[2]])
        pts, _ = trimesh.sample.sample_surface(mesh, points, seed=rng)
        clouds[i] = pts
        kinds.append(kind)
    return clouds, kinds


def unit_sphere(cloud: Tensor) -> Tensor:
    """(B, N, 3) -> centred on the mean, scaled so that the farthest point is at radius 1."""
    centred = cloud - cloud.mean(dim=1, keepdim=True)
    radius = torch.linalg.vector_norm(centred, dim=-1).amax(dim=1).clamp_min(1e-12)
    return centred / radius[:, None, None]


def augment(cloud: Tensor, generator: torch.Generator) -> Tensor:
    """One augmented view of each cloud (B, N, 3): the PATCH_SHARE nearest points of a random
    point replaced by copies of random remaining ones (the size stays N), a rotation about z,
    an isotropic scale in SCALE_RANGE and Gaussian jitter."""
    b, n, _ = cloud.shape
    dev, dt = cloud.device, cloud.dtype
    drop = max(1, int(PATCH_SHARE * n))
    centre = cloud[torch.arange(b, device=dev), torch.randint(0, n, (b,), generator=generator)]
    nearest = torch.linalg.vector_norm(cloud - centre[:, None], dim=-1).argsort(dim=1)
    kept = nearest[:, drop:]
    refill = kept.gather(1, torch.randint(0, n - drop, (b, drop), generator=generator))
    out = cloud.gather(1, torch.cat([kept, refill], dim=1)[..., None].expand(-1, -1, 3))
    angle = torch.rand(b, generator=generator) * 2 * math.pi
    cos, sin = torch.cos(angle).to(dt), torch.sin(angle).to(dt)
    zero, one = torch.zeros_like(cos), torch.ones_like(cos)
    rot = torch.stack(
        [
            torch.stack([cos, -sin, zero], -1),
            torch.stack([sin, cos, zero], -1),
            torch.stack([zero, zero, one], -1),
        ],
        dim=1,
    ).to(dev)  # (B, 3, 3)
    low, high = SCALE_RANGE
    scale = (low + (high - low) * torch.rand(b, generator=generator)).to(dev, dt)
    jitter = torch.randn(out.shape, generator=generator).to(dev, dt) * JITTER
    return scale[:, None, None] * out @ rot.transpose(1, 2) + jitter


class PretextHeads(nn.Module):
    """The denoising head on the local features and the projection head on the global code."""

    def __init__(self, encoder: DeCoEncoder, projection: int = 128) -> None:
        super().__init__()
        cfg = encoder.cfg
        self.denoise = nn.Linear(cfg.local_widths[-1], 3)
        # zero at the start: the denoised cloud is the noisy one (ratio 1), so the steps go to
        # learning the displacement rather than to unlearning a random one (measured: 0.991 of
        # the noise's error after 100 steps against 0.997 after 150 from a random head)
        nn.init.zeros_(self.denoise.weight)
        nn.init.zeros_(self.denoise.bias)
        self.project = nn.Sequential(
            nn.Linear(cfg.code_dim, cfg.w(256)), nn.ReLU(), nn.Linear(cfg.w(256), projection)
        )


def denoising_loss(
    encoder: DeCoEncoder,
    heads: PretextHeads,
    clean: Tensor,
    generator: torch.Generator,
    noise: float = NOISE_STD,
) -> tuple[Tensor, Tensor]:
    """(loss, the noise's own error): mean squared distance to the clean points (B, N, 3)
    after and before the predicted displacement."""
    noisy = clean + torch.randn(clean.shape, generator=generator).to(clean) * noise
    denoised = noisy + heads.denoise(encoder.local_features(noisy))
    loss = (denoised - clean).square().sum(-1).mean()
    return loss, (noisy - clean).square().sum(-1).mean().detach()


def contrastive_logits(
    encoder: DeCoEncoder, heads: PretextHeads, clouds: Tensor, generator: torch.Generator
) -> tuple[Tensor, Tensor]:
    """(similarities (V S, V S) / TEMPERATURE with the diagonal masked, labels (V S,)) of VIEWS
    augmented views of each of the S clouds (S, N, 3)."""
    s = clouds.shape[0]
    views = torch.cat([augment(clouds, generator) for _ in range(VIEWS)])
    z = F.normalize(heads.project(encoder.global_code(views)), dim=-1)
    logits = z @ z.T / TEMPERATURE
    logits = logits.masked_fill(torch.eye(len(z), dtype=torch.bool, device=z.device), -1e9)
    return logits, torch.arange(s, device=clouds.device).repeat(VIEWS)


def supervised_contrastive_loss(logits: Tensor, labels: Tensor) -> Tensor:
    """Mean over anchors of -mean log-probability of their positives (same label, not self)."""
    positive = (labels[:, None] == labels[None]) & ~torch.eye(
        len(labels), dtype=torch.bool, device=labels.device
    )
    log_prob = logits - torch.logsumexp(logits, dim=1, keepdim=True)
    return -(log_prob * positive).sum(1).div(positive.sum(1).clamp_min(1)).mean()


def view_match_accuracy(logits: Tensor, labels: Tensor) -> float:
    """Share of views whose most similar other view shows the same shape."""
    return (labels[logits.argmax(dim=1)] == labels).float().mean().item()


def pretrain_step(
    encoder: DeCoEncoder,
    heads: PretextHeads,
    optimiser: torch.optim.Optimizer,
    clouds: Tensor,
    generator: torch.Generator,
    noise: float = NOISE_STD,
) -> dict[str, float]:
    """One optimiser step on both pretext tasks for a batch of full-object clouds (S, N, 3),
    already in the pretraining frame."""
    denoise, noise_error = denoising_loss(encoder, heads, clouds, generator, noise)
    logits, labels = contrastive_logits(encoder, heads, clouds, generator)
    contrast = supervised_contrastive_loss(logits, labels)
    optimiser.zero_grad(set_to_none=True)
    (denoise + contrast).backward()
    optimiser.step()
    return {
        "denoise": denoise.item(),
        "noise": noise_error.item(),
        "contrast": contrast.item(),
        "view_match": view_match_accuracy(logits.detach(), labels),
    }


def to_frame(clouds_m: np.ndarray) -> Tensor:
    """Corpus clouds in metres -> the pretraining frame (module docstring)."""
    return torch.from_numpy((clouds_m / np.asarray(NORMALISE)).astype(np.float32))


@torch.no_grad()
def pretext_metrics(
    encoder: DeCoEncoder,
    heads: PretextHeads,
    clouds: Tensor,
    batch_size: int,
    noise: float,
    seed: int,
) -> dict[str, float]:
    """The pretext tasks on held-out clouds (V, N, 3), fixed noise and views: mean denoised
    error against the noise's own, and view-match accuracy within batches of batch_size
    shapes against its chance level 3 / (4 S - 1)."""
    was_training = encoder.training
    encoder.eval()
    heads.eval()
    generator = torch.Generator().manual_seed(seed)
    sums = {"denoise": 0.0, "noise": 0.0, "contrast": 0.0, "view_match": 0.0, "chance": 0.0}
    batches = 0
    device = next(encoder.parameters()).device
    for start in range(0, len(clouds) - batch_size + 1, batch_size):
        chunk = clouds[start : start + batch_size].to(device)
        denoise, noise_error = denoising_loss(encoder, heads, chunk, generator, noise)
        logits, labels = contrastive_logits(encoder, heads, chunk, generator)
        sums["denoise"] += denoise.item()
        sums["noise"] += noise_error.item()
        sums["contrast"] += supervised_contrastive_loss(logits, labels).item()
        sums["view_match"] += view_match_accuracy(logits, labels)
        sums["chance"] += (VIEWS - 1) / (VIEWS * len(chunk) - 1)
        batches += 1
    encoder.train(was_training)
    heads.train(was_training)
    out = {k: v / max(1, batches) for k, v in sums.items()}
    out["denoise_ratio"] = out["denoise"] / out["noise"] if out["noise"] else float("nan")
    return out


def state_hash(state: dict[str, Tensor]) -> str:
    """A hash of a state dict's names and values (what a run started from it depends on)."""
    digest = hashlib.sha256()
    for name in sorted(state):
        digest.update(name.encode())
        digest.update(state[name].detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


@dataclass
class PretrainResult:
    path: Path
    report: dict[str, Any]
    history: list[dict[str, float]]
    run_id: str | None


def pretrain(
    cfg: Any,
    deco: DeCoConfig,
    out_path: Path,
    tracker: Any | None = None,
    tags: dict[str, str] | None = None,
    progress: bool = True,
) -> PretrainResult:
    """The pretrain_deco stage (module docstring). cfg: l2g.config.PretrainConfig; deco: the
    encoder to pretrain (the downstream models' DeCoConfig). Writes out_path atomically.
    (~95 lines: corpus, loop, metrics before and after, report and weights in the order they
    run; the pretext step and metrics are their own functions.)"""
    from tqdm import tqdm

    from l2g.device import flush_denormals_, resolve_device
    from l2g.io import save_torch

    device = resolve_device(cfg.device)
    tick = time.perf_counter()
    train_m, kinds = corpus_clouds(cfg.shapes, cfg.points, cfg.seed)
    val_m, _ = corpus_clouds(cfg.val_shapes, cfg.points, cfg.seed, first=cfg.shapes)
    corpus_seconds = time.perf_counter() - tick
    train_clouds, val_clouds = to_frame(train_m), to_frame(val_m)

    torch.manual_seed(cfg.seed)
    encoder = DeCoEncoder(deco).to(device)
    heads = PretextHeads(encoder).to(device)
    params = [*encoder.parameters(), *heads.parameters()]
    optimiser = torch.optim.Adam(params, lr=cfg.lr)
    before = pretext_metrics(encoder, heads, val_clouds, cfg.batch_size, cfg.noise, cfg.seed)

    run_id = None
    if tracker is not None:
        run_id = tracker.start(
            "main",
            "pretrain-deco",
            {"stage": "pretrain_deco", "study": "main", "model": "deco", **(tags or {})},
            {"pretrain": dataclasses.asdict(cfg), "deco": dataclasses.asdict(deco)},
        )
        tracker.log_metrics(run_id, {f"val_{k}": v for k, v in before.items()}, 0)

    with ended(tracker, run_id):
        generator = torch.Generator().manual_seed(cfg.seed)
        history: list[dict[str, float]] = []
        window = MetricWindow()
        train_tick = time.perf_counter()
        encoder.train()
        for step in tqdm(range(cfg.steps), disable=not progress, desc="pretrain deco"):
            rng = np.random.default_rng([cfg.seed, step, 0xDEC0])
            pick = rng.choice(len(train_clouds), size=cfg.batch_size, replace=False)
            batch = train_clouds[torch.from_numpy(pick)].to(device)
            values = pretrain_step(encoder, heads, optimiser, batch, generator, cfg.noise)
            flush_denormals_(encoder)
            flush_denormals_(heads)
            window.add(values)
            if (step + 1) % 10 == 0 or step + 1 == cfg.steps:
                row = {**window.flush(), "step": step + 1}
                history.append(row)
                if tracker is not None:
                    tracker.log_metrics(
                        run_id, {k: v for k, v in row.items() if k != "step"}, step + 1
                    )
        train_seconds = time.perf_counter() - train_tick
        after = pretext_metrics(encoder, heads, val_clouds, cfg.batch_size, cfg.noise, cfg.seed)
        state = {k: v.detach().cpu() for k, v in encoder.state_dict().items()}
        report = {
            "shapes": cfg.shapes,
            "val_shapes": cfg.val_shapes,
            "points": cfg.points,
            "steps": cfg.steps,
            "batch_size": cfg.batch_size,
            "corpus_kinds": {k: kinds.count(k) for k in sorted(set(kinds))},
            "corpus_seconds": round(corpus_seconds, 1),
            "seconds": round(train_seconds, 1),
            "seconds_per_step": round(train_seconds / cfg.steps, 3),
            "before": before,
            "after": after,
            "targets": {
                "denoise_below_noise": after["denoise"] < after["noise"],
                "view_match_above_chance": after["view_match"] > 2 * after["chance"],
            },
            "hash": state_hash(state),
        }
        if tracker is not None:
            tracker.log_metrics(run_id, {f"val_{k}": v for k, v in after.items()}, cfg.steps)
        payload = {
            "format": PRETRAINED_FORMAT,
            "version": PRETRAINED_VERSION,
            "deco_config": dataclasses.asdict(deco),
            "state_dict": state,
            "metrics": {"before": before, "after": after},
            "hash": report["hash"],
        }
        save_torch(out_path, payload)
        if tracker is not None:
            tracker.log_artifact(run_id, out_path, "weights")
    return PretrainResult(Path(out_path), report, history, run_id)


def deco_config(model: ModelConfig) -> DeCoConfig:
    """The DeCo encoder of a profile's model section (the pretrained one and the +DeCo models')."""
    d = model.deco
    return DeCoConfig(
        width_factor=d.width_factor, k_local=d.k_local, k_global=d.k_global, rank=d.rank
    )


def load_pretrained(path: str | Path, deco: DeCoConfig | None = None) -> dict[str, Any]:
    """The pretrain_deco stage's payload (torch.load weights_only); refuses another file, another
    version or, when `deco` is given, weights of another encoder size."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no pretrained DeCo weights (run `dvc repro pretrain_deco`)")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise ValueError(
            f"{path}: not a torch file that loads safely (torch.load with weights_only=True "
            f"refused it: {type(err).__name__})"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != PRETRAINED_FORMAT:
        raise ValueError(f"{path}: not pretrained DeCo weights of l2g-exp")
    if payload.get("version") != PRETRAINED_VERSION:
        raise ValueError(f"{path}: version {payload.get('version')}, expected {PRETRAINED_VERSION}")
    if deco is not None and payload["deco_config"] != dataclasses.asdict(deco):
        raise ValueError(
            f"{path}: weights of DeCo {payload['deco_config']}, the model needs "
            f"{dataclasses.asdict(deco)}; rerun pretrain_deco"
        )
    return payload
