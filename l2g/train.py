"""One training loop for the models (L2G and GPNet, on PointNet++ or DeCo): examples, batches,
checkpoints, resume, MLflow.

Examples. Each training example is one rendered view of a training object (REFERENCE.md,
"L2G details (code)"): the view's points cleaned (table removed, cropped) and resampled to a
fixed size N (`l2g.dataset.model_cloud`, the same cloud for a view every time), then the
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

GPNet (`l2g.models.gpnet`) trains on the same views: each view's proposals are formed and
labelled once (its training cells drawn from the view's seed), and each step draws
`model.gpnet.train_proposals` of them (half positive) and `grasp_samples` of the view's
annotated grasps (the classifier pool above, half successful) with generators seeded by
(seed, step), as the classifier draws.

Encoders (`l2g.config.MODELS`). l2g uses PointNet++; l2g_deco the DeCo encoder initialised from
the pretrain_deco stage's weights, l2g_deco_scratch an untrained DeCo (the control). With
model.deco.finetune false the DeCo encoder is frozen: its features of every (fixed) training
and validation cloud are computed once and the heads train on them.

Checkpoints. Every `checkpoint_every` steps and at the end, written atomically to
<run_dir>/checkpoint.pt: weights, optimiser, step, history, the model config and the hash of
everything that shapes the run. A run finding a checkpoint with the same hash resumes from it;
a different hash starts over. Loaded with torch.load(weights_only=True).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor

from l2g.config import MODELS, Config, ModelConfig, TrainConfig, config_from_dict, deep_merge
from l2g.dataset import DataSet, fraction_subset, model_cloud, read_npz, view_points, view_rng
from l2g.grasp import ordered_to_canonical_cos
from l2g.io import atomic_path, source_hash
from l2g.losses import l2g_loss
from l2g.models.deco import DeCoConfig
from l2g.models.geometry import NORMALISE
from l2g.models.gpnet import (
    GPNet,
    GPNetConfig,
    Proposals,
    ProposalTargets,
    ViewCandidates,
    collate_targets,
    gpnet_loss,
    sample_targets,
    view_candidates,
)
from l2g.models.l2g_net import L2GConfig, L2GNet
from l2g.models.pointnet2 import PointNet2Config, PointNet2Indices, farthest_point_sample_np
from l2g.render import visible_contacts
from l2g.tracking import MetricWindow

CHECKPOINT_FORMAT = "l2g-exp-checkpoint"
CHECKPOINT_VERSION = 1
# The source the trained runs depend on (run_hash; dvc.yaml's train deps list the same model
# files): the models the loop trains, not every file in l2g/models.
MODEL_CODE = (
    "models/__init__.py",
    "models/geometry.py",
    "models/pointnet2.py",
    "models/l2g_net.py",
    "models/encoders.py",
    "models/gpnet.py",
)
DECO_CODE = ("models/deco.py", "pretrain.py")  # the +DeCo models' too (dvc.yaml: train_deco)
TRAIN_CODE = ("train.py", "losses.py", "dataset.py", *MODEL_CODE, "render.py", "grasp.py")


def uses_deco(name: str) -> bool:
    return MODELS[name][1] == "deco"


def train_code(name: str) -> tuple[str, ...]:
    """The l2g/ files a model's training run depends on."""
    return TRAIN_CODE + (DECO_CODE if uses_deco(name) else ())


_SCALE = np.asarray(NORMALISE, dtype=np.float32)


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: unreadable, another model, an incompatible config."""


# ---------------------------------------------------------------------------- examples


@dataclass
class ViewExample:
    """One training view, normalised frame. cloud (N, 3); targets (T, 3); pos_c1, pos_c2
    (P, 3), pos_cos (P,); cls_c1, cls_c2 (Q, 3), cls_cos (Q,), cls_label (Q,) bool."""

    obj_id: str
    view: int
    cloud: np.ndarray
    targets: np.ndarray
    pos_c1: np.ndarray
    pos_c2: np.ndarray
    pos_cos: np.ndarray
    cls_c1: np.ndarray
    cls_c2: np.ndarray
    cls_cos: np.ndarray
    cls_label: np.ndarray
    indices: PointNet2Indices | None = None
    tree: cKDTree | None = None
    encoded: tuple[Tensor, Tensor] | None = None  # a frozen encoder's output, batch 1
    box: np.ndarray | None = None  # (2, 3) the object mesh's bounding box, metres (GPNet)
    gpnet: ViewCandidates | None = None  # GPNet's labelled proposals of the view


def view_example(
    obj_id: str,
    view: int,
    points: np.ndarray,
    grasps: dict[str, np.ndarray],
    n_points: int,
    seed: int,
    radius: float,
) -> ViewExample | None:
    """The example of one view (module docstring), or None when no positive contact is
    visible. points: the view's raw points (P, 3), metres; grasps: the object's annotation."""
    cloud = model_cloud(points, n_points, view_rng(seed, obj_id, view))
    contacts = grasps["contacts"].astype(np.float32)
    visible = visible_contacts(cloud, contacts, radius)  # (G, 2)
    first = np.concatenate([np.flatnonzero(visible[:, 0]), np.flatnonzero(visible[:, 1])])
    order = np.concatenate([np.zeros(visible[:, 0].sum(), int), np.ones(visible[:, 1].sum(), int)])
    c1, c2 = contacts[first, order], contacts[first, 1 - order]
    # the network's pitch is relative to the order (c1, c2): l2g.grasp.ordered_to_canonical_cos
    cos = ordered_to_canonical_cos(np.stack([c1, c2], axis=1), grasps["cos"][first])
    cos = cos.astype(np.float32)
    label = grasps["success"][first].astype(bool)
    if not label.any():
        return None
    near = cKDTree(c1[label]).query(cloud, k=1, distance_upper_bound=radius)[0]
    targets = cloud[near <= radius]
    if len(targets) == 0:
        return None
    return ViewExample(
        obj_id=obj_id,
        view=view,
        cloud=cloud / _SCALE,
        targets=targets / _SCALE,
        pos_c1=c1[label] / _SCALE,
        pos_c2=c2[label] / _SCALE,
        pos_cos=cos[label],
        cls_c1=c1 / _SCALE,
        cls_c2=c2 / _SCALE,
        cls_cos=cos,
        cls_label=label,
    )


def mesh_box(path: Path) -> np.ndarray:
    """(2, 3) the bounding box of the mesh at path (metres, its scene pose)."""
    import trimesh

    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as err:
        raise ValueError(f"{path}: unreadable mesh ({err})") from None
    return np.asarray(mesh.bounds, dtype=np.float64)


def load_examples(
    root: Path,
    split: str,
    n_points: int,
    seed: int,
    radius: float,
    boxes: bool = False,
    fraction: float = 1.0,
    data_seed: int = 0,
) -> tuple[list[list[ViewExample]], int]:
    """Per object of `split` of the set at root, the examples of its views (objects without
    any usable view are left out); and the number of views left out. boxes: also read each
    object's mesh bounding box (GPNet's training cells). fraction < 1: only the objects of
    `l2g.dataset.fraction_subset(objects, fraction, data_seed)`."""
    ds = DataSet(Path(root))
    objects = ds.objects(split)
    if fraction < 1.0:
        objects = fraction_subset(objects, fraction, data_seed)
    per_object, dropped = [], 0
    for obj in objects:
        views = read_npz(ds.views(obj["id"]), ("points", "offsets"))
        grasps = read_npz(ds.grasps(obj["id"]), ("contacts", "cos", "success"))
        box = mesh_box(ds.mesh(obj["id"])) if boxes else None
        examples = []
        for v in range(len(views["offsets"]) - 1):
            ex = view_example(obj["id"], v, view_points(views, v), grasps, n_points, seed, radius)
            if ex is None:
                dropped += 1
            else:
                ex.box = box
                examples.append(ex)
        if examples:
            per_object.append(examples)
    return per_object, dropped


def epoch_order(n_objects: int, seed: int, epoch: int) -> tuple[np.ndarray, np.random.Generator]:
    """The object permutation of an epoch and the generator that picks each object's view."""
    rng = np.random.default_rng([seed, epoch, 0x5EED])
    return rng.permutation(n_objects), rng


def batch_schedule(
    objects: Sequence[Sequence[ViewExample]], batch_size: int, seed: int, start_step: int
) -> Iterator[list[ViewExample]]:
    """The batches from step `start_step` on: one random view per object per epoch, epochs
    concatenated; the same batches for a step whatever step the iteration started at."""
    n = len(objects)
    position = start_step * batch_size
    epoch, offset = divmod(position, n)
    pending: list[ViewExample] = []
    while True:
        perm, rng = epoch_order(n, seed, epoch)
        picks = [objects[i][int(rng.integers(len(objects[i])))] for i in perm]
        pending.extend(picks[offset:])
        offset = 0
        epoch += 1
        while len(pending) >= batch_size:
            yield pending[:batch_size]
            pending = pending[batch_size:]


def _draw(pool: np.ndarray, size: int, rng: np.random.Generator) -> np.ndarray:
    if size == 0 or len(pool) == 0:
        return pool[:0]
    return rng.choice(pool, size=size, replace=len(pool) < size)


def classifier_draw(
    ex: ViewExample, grasps: int, positive: float, rng: np.random.Generator
) -> np.ndarray:
    """Indices (grasps,) into ex.cls_*: round(positive * grasps) positives, the rest negative;
    a view with no negative (or no positive) fills up from the other class."""
    pos, neg = np.flatnonzero(ex.cls_label), np.flatnonzero(~ex.cls_label)
    n_pos = round(positive * grasps) if len(neg) else grasps
    n_pos = n_pos if len(pos) else 0
    idx = np.concatenate([_draw(pos, n_pos, rng), _draw(neg, grasps - n_pos, rng)])
    return rng.permutation(idx)


def _pad(arrays: Sequence[np.ndarray], width: int) -> tuple[np.ndarray, np.ndarray]:
    size = max(len(a) for a in arrays)
    out = np.zeros((len(arrays), size, width), dtype=np.float32)
    mask = np.zeros((len(arrays), size), dtype=bool)
    for b, a in enumerate(arrays):
        out[b, : len(a)] = a.reshape(len(a), width)
        mask[b, : len(a)] = True
    return out, mask


def _neighbours(ex: ViewExample, draw: np.ndarray, nn_: int) -> np.ndarray:
    """(G, nn) int64: the nn nearest cloud points of the drawn grasps' first contacts."""
    if ex.tree is None:
        ex.tree = cKDTree(ex.cloud)
    _, idx = ex.tree.query(ex.cls_c1[draw], k=nn_)
    return np.asarray(idx, dtype=np.int64).reshape(len(draw), nn_)


def collate(
    batch: Sequence[ViewExample],
    cfg: TrainConfig,
    rng: np.random.Generator,
    device: torch.device,
    nn_: int,
    variant: str = "full",
    m: int = 0,
) -> dict[str, Any]:
    """Tensors on `device` for `L2GNet.forward_train` and `l2g_loss`; nn_: the network's
    neighbourhood size. The ablation variants without a learned sampler get their `m`
    training contacts here ("contacts", (B, m) long): fps the farthest points from a random
    start, no_sample a random subset of the cloud's points (each step a new draw, so the
    regression sees every point over the run)."""
    contacts = None
    if variant == "fps":
        starts = rng.integers(0, len(batch[0].cloud), size=len(batch))
        contacts = np.stack(
            [
                farthest_point_sample_np(ex.cloud, m, int(s))
                for ex, s in zip(batch, starts, strict=True)
            ]
        )
    elif variant == "no_sample":
        contacts = np.stack([rng.choice(len(ex.cloud), size=m, replace=False) for ex in batch])
    draws = [
        classifier_draw(ex, cfg.classifier_grasps, cfg.classifier_positive, rng) for ex in batch
    ]
    targets, target_mask = _pad([ex.targets for ex in batch], 3)
    pos_c1, pos_mask = _pad([ex.pos_c1 for ex in batch], 3)
    pos_c2, _ = _pad([ex.pos_c2 for ex in batch], 3)
    pos_cos, _ = _pad([ex.pos_cos for ex in batch], 1)

    def t(x: np.ndarray) -> Tensor:
        return torch.from_numpy(np.ascontiguousarray(x)).to(device)

    return {
        "cloud": t(np.stack([ex.cloud for ex in batch])),
        "sample_targets": t(targets),
        "sample_mask": t(target_mask),
        "pos_c1": t(pos_c1),
        "pos_c2": t(pos_c2),
        "pos_cos": t(pos_cos[..., 0]),
        "pos_mask": t(pos_mask),
        "cls_c1": t(np.stack([ex.cls_c1[d] for ex, d in zip(batch, draws, strict=True)])),
        "cls_neighbours": t(
            np.stack([_neighbours(ex, d, nn_) for ex, d in zip(batch, draws, strict=True)])
        ),
        "cls_c2": t(np.stack([ex.cls_c2[d] for ex, d in zip(batch, draws, strict=True)])),
        "cls_cos": t(np.stack([ex.cls_cos[d] for ex, d in zip(batch, draws, strict=True)])),
        "cls_labels": t(np.stack([ex.cls_label[d] for ex, d in zip(batch, draws, strict=True)])),
        "indices": stack_indices([ex.indices for ex in batch]).to(device)
        if all(ex.indices is not None for ex in batch)
        else None,
        "encoded": tuple(torch.cat(parts).to(device) for parts in zip(*encoded, strict=True))
        if (encoded := [ex.encoded for ex in batch]) and all(e is not None for e in encoded)
        else None,
        "contacts": None if contacts is None else t(contacts.astype(np.int64)),
    }


def gpnet_collate(
    batch: Sequence[ViewExample],
    cfg: GPNetConfig,
    rng: np.random.Generator,
    device: torch.device,
) -> dict[str, Any]:
    """GPNet's batch: each view's draw of proposals and grasp samples (`sample_targets`, a
    generator seeded from rng), padded (`collate_targets`), with the clouds, indices and
    precomputed features as `collate`'s."""
    generator = torch.Generator().manual_seed(int(rng.integers(0, 2**62)))
    scale = torch.as_tensor(_SCALE)
    views = []
    for ex in batch:
        if ex.gpnet is None:
            raise ValueError(f"{ex.obj_id} view {ex.view}: GPNet's proposals were not prepared")
        cloud_m = torch.from_numpy(ex.cloud) * scale
        views.append(
            sample_targets(
                cloud_m,
                ex.gpnet,
                torch.from_numpy(ex.cls_c1) * scale,
                torch.from_numpy(ex.cls_c2) * scale,
                torch.from_numpy(ex.cls_cos),
                torch.from_numpy(ex.cls_label),
                cfg,
                generator,
            )
        )

    def t(x: np.ndarray) -> Tensor:
        return torch.from_numpy(np.ascontiguousarray(x)).to(device)

    encoded = [ex.encoded for ex in batch]
    return {
        "cloud": t(np.stack([ex.cloud for ex in batch])),
        "gpnet": collate_targets(views).to(device),
        "indices": stack_indices([ex.indices for ex in batch]).to(device)
        if all(ex.indices is not None for ex in batch)
        else None,
        "encoded": tuple(torch.cat(parts).to(device) for parts in zip(*encoded, strict=True))
        if all(e is not None for e in encoded)
        else None,
    }


def make_batch(
    net: torch.nn.Module,
    batch: Sequence[ViewExample],
    cfg: TrainConfig,
    rng: np.random.Generator,
    device: torch.device,
) -> dict[str, Any]:
    """The batch the network's step takes (`collate` for L2G, `gpnet_collate` for GPNet)."""
    if isinstance(net, GPNet):
        return gpnet_collate(batch, net.cfg, rng, device)
    return collate(batch, cfg, rng, device, net.cfg.nn, net.cfg.variant, net.cfg.m)


def precompute_gpnet(examples: Sequence[ViewExample], cfg: GPNetConfig, seed: int) -> None:
    """GPNet's labelled proposals of every example (`view_candidates`), once; the training
    cells of a view drawn from (seed, object, view)."""
    scale = torch.as_tensor(_SCALE)
    for ex in examples:
        if ex.gpnet is not None:
            continue
        if ex.box is None:
            raise ValueError(f"{ex.obj_id}: GPNet needs the mesh's bounding box")
        ex.gpnet = view_candidates(
            torch.from_numpy(ex.cloud) * scale,
            ex.box[0],
            ex.box[1],
            torch.from_numpy(ex.pos_c1) * scale,
            torch.from_numpy(ex.pos_c2) * scale,
            torch.from_numpy(ex.pos_cos),
            cfg,
            view_rng(seed, ex.obj_id, ex.view),
        )


def stack_indices(parts: Sequence[PointNet2Indices | None]) -> PointNet2Indices:
    """Per-cloud indices (batch 1 each) -> one batch."""
    return PointNet2Indices(
        centres=tuple(torch.cat(t) for t in zip(*(p.centres for p in parts), strict=True)),
        groups=tuple(
            tuple(torch.cat(s) for s in zip(*scales, strict=True))
            for scales in zip(*(p.groups for p in parts), strict=True)
        ),
        nn_idx=tuple(torch.cat(t) for t in zip(*(p.nn_idx for p in parts), strict=True)),
        nn_weight=tuple(torch.cat(t) for t in zip(*(p.nn_weight for p in parts), strict=True)),
    )


def precompute_indices(net: L2GNet, examples: Sequence[ViewExample]) -> None:
    """The encoder's sampling and grouping indices of every example's fixed cloud, on the CPU,
    computed once (they depend on the cloud only; REFERENCE.md, the encoder)."""
    for ex in examples:
        if ex.indices is None:
            ex.indices = net.encoder.precompute(torch.from_numpy(ex.cloud)[None])


@torch.no_grad()
def precompute_features(
    net: L2GNet, examples: Sequence[ViewExample], device: torch.device, batch: int = 8
) -> None:
    """A frozen encoder's output for every example's fixed cloud, computed once (kept on the
    CPU, moved to the device per batch)."""
    todo = [ex for ex in examples if ex.encoded is None]
    net.encoder.eval()
    for i in range(0, len(todo), batch):
        chunk = todo[i : i + batch]
        clouds = torch.from_numpy(np.stack([ex.cloud for ex in chunk])).to(device)
        points, glob = net.encoder(clouds)
        for j, ex in enumerate(chunk):
            ex.encoded = (points[j : j + 1].cpu(), glob[j : j + 1].cpu())


# ------------------------------------------------------------------ precomputation cache
# What is computed once per training view and depends only on the view and a few settings
# (the encoder's sampling indices, a frozen encoder's features, GPNet's labelled proposals)
# is the same in every run that sees the view: the main runs, the study runs, every seed of
# a fixed resampling. It is kept under data/cache/, one file per kind and settings, keyed per
# view by a digest of the arrays it is computed from, so that a run on a subset (a training
# fraction) finds its views and a changed view is recomputed. Deleting the folder is safe.

_CACHED_TYPES = {
    t.__name__: t for t in (PointNet2Indices, ViewCandidates, Proposals, ProposalTargets)
}


def _pack(value: Any) -> Any:
    """A dataclass of tensors (nested) as plain dicts and tuples, for torch.save(weights_only)."""
    if dataclasses.is_dataclass(value):
        fields = {f.name: _pack(getattr(value, f.name)) for f in dataclasses.fields(value)}
        return {"__type__": type(value).__name__, **fields}
    if isinstance(value, (tuple, list)):
        return tuple(_pack(v) for v in value)
    return value


def _unpack(value: Any) -> Any:
    if isinstance(value, dict) and "__type__" in value:
        fields = {k: _unpack(v) for k, v in value.items() if k != "__type__"}
        return _CACHED_TYPES[value["__type__"]](**fields)
    if isinstance(value, tuple):
        return tuple(_unpack(v) for v in value)
    return value


def example_digest(ex: ViewExample, *arrays: np.ndarray | None) -> str:
    """A view's cache key: its object, view and the bytes of its cloud and `arrays`."""
    digest = hashlib.sha256(f"{ex.obj_id}/{ex.view}".encode())
    for a in (ex.cloud, *arrays):
        if a is not None:
            digest.update(np.ascontiguousarray(a).tobytes())
    return digest.hexdigest()[:24]


def cached(
    examples: Sequence[ViewExample],
    attribute: str,
    folder: Path | None,
    settings: Any,
    compute: Any,  # Callable[[list[ViewExample]], None]: sets `attribute` of each example
    inputs: Any = lambda ex: (),  # Callable[[ViewExample], tuple]: the arrays besides the cloud
) -> int:
    """Set `attribute` of every example from the cache file of (attribute, settings) under
    folder, computing (and adding) the views it lacks; folder None: compute them all.
    Returns how many were computed. An unreadable cache file is recomputed, not an error."""
    from l2g.tracking import params_hash

    if folder is None:
        compute(list(examples))
        return len(examples)
    path = Path(folder) / f"{attribute}-{params_hash({'settings': settings})}.pt"
    stored: dict[str, Any] = {}
    if path.is_file():
        try:
            # memory-mapped: a run reads the pages of its own views only (GPNet's proposals
            # cache is ~2 GB: 7 s to read whole, 0.3 s mapped)
            stored = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
        except Exception:
            stored = {}
    keys = [example_digest(ex, *inputs(ex)) for ex in examples]
    todo = []
    for ex, key in zip(examples, keys, strict=True):
        if key in stored:
            setattr(ex, attribute, _unpack(stored[key]))
        else:
            todo.append((ex, key))
    if todo:
        compute([ex for ex, _ in todo])
        stored.update({key: _pack(getattr(ex, attribute)) for ex, key in todo})
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            torch.save(stored, tmp)
    return len(todo)


def state_digest(module: torch.nn.Module) -> str:
    """A digest of a module's weights (the frozen encoder a features cache belongs to)."""
    digest = hashlib.sha256()
    for name, tensor in sorted(module.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:24]


# ------------------------------------------------------------------------------ models


def deco_config(model: ModelConfig) -> DeCoConfig:
    d = model.deco
    return DeCoConfig(
        width_factor=d.width_factor, k_local=d.k_local, k_global=d.k_global, rank=d.rank
    )


def encoder_config(model: ModelConfig, encoder: str = "pointnet2") -> PointNet2Config | DeCoConfig:
    """The encoder of a profile's model section: PointNet++ ("pointnet2") or DeCo ("deco")."""
    if encoder == "deco":
        return deco_config(model)
    return PointNet2Config().scaled(model.encoder.npoint_factor, model.encoder.width_factor)


def l2g_config(model: ModelConfig, encoder: str = "pointnet2") -> L2GConfig:
    """The network of a profile's model section, with PointNet++ or DeCo as its encoder."""
    return L2GConfig(encoder=encoder_config(model, encoder), **dataclasses.asdict(model.l2g))


def gpnet_config(model: ModelConfig, encoder: str = "pointnet2") -> GPNetConfig:
    """GPNet of a profile's model section, with PointNet++ or DeCo as its encoder."""
    return GPNetConfig(encoder=encoder_config(model, encoder), **dataclasses.asdict(model.gpnet))


def build_model(name: str, model: ModelConfig) -> L2GNet | GPNet:
    """The untrained network of model `name` (l2g.config.MODELS)."""
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}; known: {', '.join(MODELS)}")
    network, encoder, _ = MODELS[name]
    if network == "gpnet":
        return GPNet(gpnet_config(model, encoder))
    return L2GNet(l2g_config(model, encoder))


def frozen_encoder(name: str, model: ModelConfig) -> bool:
    """Whether the model trains its heads on a fixed encoder (DeCo without finetune)."""
    return uses_deco(name) and not model.deco.finetune


def load_pretrained_encoder(net: L2GNet, path: Path, model: ModelConfig) -> dict[str, Any]:
    """Load the pretrain_deco stage's encoder weights into net.encoder; their metadata."""
    from l2g.pretrain import load_pretrained

    payload = load_pretrained(path, deco_config(model))
    net.encoder.load_state_dict(payload["state_dict"])
    return payload


DENORMAL = 1e-30  # |w| below this is flushed to zero (float32 denormals start at 1.2e-38)


@torch.no_grad()
def flush_denormals_(module: torch.nn.Module) -> None:
    """Set weights of magnitude below DENORMAL to zero, in place.

    Adam with L2 weight decay walks the weights that get no data gradient (units a ReLU has
    switched off) towards zero until they are float32 denormals; CPU matrix kernels run about
    170 times slower on denormal operands (measured on a 768 x 256 layer: 1050 ms against
    6 ms), and torch.set_flush_denormal does not reach them. Flushing after each step keeps
    training and inference at full speed; the values lost are below 1e-30.
    """
    for p in module.parameters():
        p.masked_fill_(p.abs() < DENORMAL, 0.0)


def flush_denormal_arithmetic() -> None:
    """Flush float32 denormals to zero in this process's CPU arithmetic (activations and
    gradients). GPNet's backward pass slowed from 0.25 s to 1.7 s a step once trained
    weights made denormal intermediates (measured at step 400 of the default profile: the
    same batch, fresh weights 0.2-0.4 s); values below 1.2e-38 become 0. Every training,
    evaluation and timing process sets it, for every model alike. Embree's ray casting
    (trimesh, embreex) crashes in this mode: set it only where no rendering follows."""
    torch.set_flush_denormal(True)


def resolve_device(spec: str) -> torch.device:
    """ "auto": CUDA when present, else the CPU; or an explicit torch device string."""
    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(spec)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"train.device is {spec!r} but no CUDA device is available")
    return device


def run_hash(name: str, seed: int, cfg: Config, pretrained_hash: str | None = None) -> str:
    """What shapes a training run: model, seed, model and train sections, the data, the
    training code and the pretrained weights' hash (a resumed run must be the run the current
    code would make)."""
    from l2g.tracking import params_hash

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


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write a checkpoint atomically (temp file in the same folder, then rename)."""
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def load_checkpoint(path: str | Path, model: str | None = "l2g") -> dict[str, Any]:
    """A checkpoint's payload, with torch.load(weights_only=True). Refuses a file that is not
    an l2g-exp checkpoint, is of another version or, when `model` is given, another model."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise CheckpointError(
            f"{path}: not a torch checkpoint that loads safely (torch.load with weights_only=True "
            f"refused it: {type(err).__name__})"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not an l2g-exp checkpoint")
    if payload.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint version {payload.get('version')}, this code reads "
            f"version {CHECKPOINT_VERSION}; retrain with `dvc repro`"
        )
    if model is not None and payload.get("model") != model:
        raise CheckpointError(
            f"{path}: a checkpoint of model {payload.get('model')!r}, not {model!r}"
        )
    return payload


def model_from_checkpoint(
    path: str | Path, model: str | None = "l2g", device: torch.device | str = "cpu"
) -> tuple[L2GNet | GPNet, ModelConfig, dict[str, Any]]:
    """The trained network (eval mode, on device), its model config and the payload; model
    None takes whichever model the checkpoint holds."""
    payload = load_checkpoint(path, model)
    model = model or payload.get("model")
    if model not in MODELS:
        raise CheckpointError(f"{path}: a checkpoint of an unknown model {model!r}")
    try:
        # keys this code added since the checkpoint was written take their defaults
        # (model.l2g.variant: "full", the only network before the ablation)
        defaults = json.loads(json.dumps(dataclasses.asdict(Config())))
        merged = deep_merge(defaults, {"model": payload["model_config"]}, str(path))
        model_cfg = config_from_dict(merged, str(path)).model
    except (KeyError, ValueError) as err:
        raise CheckpointError(f"{path}: incompatible model config ({err})") from None
    net = build_model(model, model_cfg)
    try:
        net.load_state_dict(payload["state_dict"])
    except RuntimeError as err:
        raise CheckpointError(
            f"{path}: the weights do not fit this code's {model} network ({err})"
        ) from None
    flush_denormals_(net)
    return net.to(device).eval(), model_cfg, payload


# --------------------------------------------------------------------------- the loop


def _classifier_stats(logits: Tensor, labels: Tensor) -> dict[str, float]:
    pred = logits > 0
    labels = labels.bool()
    positives = labels.sum().item()
    return {
        "cls_acc": (pred == labels).float().mean().item(),
        "cls_recall": (pred & labels).sum().item() / positives if positives else float("nan"),
    }


def _step_metrics(
    net: L2GNet | GPNet, batch: dict[str, Any], cfg: TrainConfig
) -> tuple[Tensor, dict[str, float]]:
    if isinstance(net, GPNet):
        out = net.forward_train(batch["cloud"], batch["gpnet"], batch["indices"], batch["encoded"])
        loss, parts = gpnet_loss(out, batch["gpnet"], net.cfg.angle_weight)
        return loss, {"loss": loss.item(), **{k: v.item() for k, v in parts.items()}}
    out = net.forward_train(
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
    )
    values = {"loss": loss.item(), **{k: v.item() for k, v in parts.items()}}
    values.update(_classifier_stats(out["cls_logits"].detach(), batch["cls_labels"]))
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
    (train-<label>) and extra tags. cache: the folder of the per-view precomputation cache
    (None: none). on_checkpoint(step, training seconds, net): called after each checkpoint
    is written (the budget study evaluates the network there; it must leave the network's
    weights as they are, and training resumes in train mode)."""
    from tqdm import tqdm

    tc = cfg.train
    device = resolve_device(tc.device)
    flush_denormal_arithmetic()
    run_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = run_dir / "checkpoint.pt"
    root = Path(data_root) / "synthetic"
    radius = tc.visible_radius

    torch.manual_seed(seed)
    net = build_model(name, cfg.model)
    init, pretrained_meta = MODELS[name][2], None
    if init == "pretrained":
        if pretrained is None:
            raise ValueError(f"model {name} starts from pretrained DeCo weights: pass pretrained=")
        pretrained_meta = load_pretrained_encoder(net, Path(pretrained), cfg.model)
    key = run_hash(name, seed, cfg, pretrained_meta["hash"] if pretrained_meta else None)
    frozen = frozen_encoder(name, cfg.model)
    if frozen:
        net.encoder.requires_grad_(False)
    is_l2g = isinstance(net, L2GNet)
    encoder_digest = state_digest(net.encoder) if frozen else None  # before any training step
    others = [p for n, p in net.named_parameters() if n != "projection.t" and p.requires_grad]
    groups = [{"params": others, "lr": tc.lr}]
    if is_l2g:  # the projection temperature's own learning rate
        groups.append({"params": [net.projection.t], "lr": tc.t_lr})
    optimiser = torch.optim.Adam(groups, weight_decay=tc.weight_decay)
    start, history, run_id, seconds = 0, [], None, 0.0
    if ckpt_path.exists():
        try:
            payload = load_checkpoint(ckpt_path, name)
        except CheckpointError:
            payload = None
        if payload is not None and payload.get("run_hash") == key:
            net.load_state_dict(payload["state_dict"])
            optimiser.load_state_dict(payload["optimiser"])
            start, history = payload["step"], payload["history"]
            run_id, seconds = payload.get("mlflow_run_id"), payload.get("seconds", 0.0)
    net.to(device)

    boxes = not is_l2g
    train_objs, dropped = load_examples(
        root, "train", cfg.model.points, seed, radius, boxes, tc.fraction, tc.data_seed
    )
    val_objs, val_dropped = load_examples(root, "val", cfg.model.points, seed, radius, boxes)
    if not train_objs:
        raise ValueError(f"{root}: no training view has a visible positive grasp")
    all_examples = [ex for views in train_objs + val_objs for ex in views]
    feature_tick = time.perf_counter()
    if frozen:
        cached(
            all_examples,
            "encoded",
            cache,
            {"encoder": encoder_digest, "code": source_hash(*DECO_CODE, "models/encoders.py")},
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
                "code": source_hash("models/gpnet.py", "models/geometry.py"),
            },  # fmt: skip
            lambda todo: precompute_gpnet(todo, net.cfg, seed),
            lambda ex: (ex.box, ex.pos_c1, ex.pos_c2, ex.pos_cos),
        )
        proposal_seconds = time.perf_counter() - proposal_tick

    l2g_cfg = cfg.model.l2g
    run_tags = {
        "stage": "train",
        "study": experiment,
        "model": name,
        "encoder": MODELS[name][1],
        "encoder_init": init,
        "encoder_frozen": frozen,
        "variant": l2g_cfg.variant if is_l2g else "full",
        "seed": seed,
        "fraction": tc.fraction,
        "steps": tc.steps,
        **({"m": l2g_cfg.m, "nn": l2g_cfg.nn} if is_l2g else {}),
        "params_hash": key,
        "profile": cfg.profile,
        **(tags or {}),
    }
    if tracker is not None:
        run_id = tracker.start(
            experiment,
            f"train-{label or f'{name}-{seed}'}",
            run_tags,
            {"model": dataclasses.asdict(cfg.model), "train": dataclasses.asdict(tc)},
            run_id=run_id,
        )

    def checkpoint(step: int) -> None:
        save_checkpoint(
            ckpt_path,
            {
                "format": CHECKPOINT_FORMAT,
                "version": CHECKPOINT_VERSION,
                "model": name,
                "model_config": json.loads(json.dumps(dataclasses.asdict(cfg.model))),
                "run_hash": key,
                "seed": seed,
                "step": step,
                "state_dict": net.state_dict(),
                "optimiser": optimiser.state_dict(),
                "history": history,
                "mlflow_run_id": run_id,
                "seconds": seconds,
            },
        )

    net.train()
    batches = batch_schedule(train_objs, tc.batch_size, seed, start)
    window = MetricWindow()
    bar = tqdm(total=tc.steps, initial=start, disable=not progress, desc=f"train {name}")
    for step in range(start, tc.steps):
        tick = time.perf_counter()
        optimiser.param_groups[0]["lr"] = tc.lr * 0.5 ** (step // tc.lr_halve_every)
        rng = np.random.default_rng([seed, step, 0xC1A55])
        batch = make_batch(net, next(batches), tc, rng, device)
        loss, values = _step_metrics(net, batch, tc)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        flush_denormals_(net)
        seconds += time.perf_counter() - tick
        window.add(values)
        done = step + 1
        if done % tc.log_every == 0 or done == tc.steps:
            row = window.flush()
            if is_l2g:
                row["sigma"] = float(net.projection.sigma().item())
            row["lr"] = optimiser.param_groups[0]["lr"]
            row["step"] = done
            if done % tc.checkpoint_every == 0 or done == tc.steps:
                row.update(validate(net, val_objs, tc, device))
            history.append(row)
            if tracker is not None:
                tracker.log_metrics(run_id, {k: v for k, v in row.items() if k != "step"}, done)
            bar.set_postfix(loss=f"{row['loss']:.3f}")
        if done % tc.checkpoint_every == 0 or done == tc.steps:
            checkpoint(done)
            if on_checkpoint is not None:
                on_checkpoint(done, seconds, net)
                net.train()
        bar.update(1)
    bar.close()

    report = training_report(name, seed, cfg, history, seconds, train_objs, dropped, val_dropped)
    report["device"] = str(device)
    report["fraction"] = tc.fraction
    if is_l2g:
        report.update(variant=l2g_cfg.variant, m=l2g_cfg.m, nn=l2g_cfg.nn)
    report["encoder"] = {
        "kind": MODELS[name][1],
        "init": init,
        "frozen": frozen,
        "feature_seconds": round(feature_seconds, 1),
        "proposal_seconds": round(proposal_seconds, 1),
        **({"pretrained": pretrained_meta["metrics"]} if pretrained_meta else {}),
    }
    if tracker is not None:
        tracker.log_artifact(run_id, ckpt_path, "checkpoint")
        tracker.finish(run_id)
    return TrainResult(ckpt_path, report, history, run_id)


def training_report(
    name: str,
    seed: int,
    cfg: Config,
    history: list[dict[str, float]],
    seconds: float,
    train_objs: Sequence[Sequence[ViewExample]],
    dropped: int,
    val_dropped: int,
) -> dict[str, Any]:
    """The training metrics file: final losses, validation, sigma over training, timing."""
    last = history[-1] if history else {}
    floor = cfg.model.l2g.sigma_floor
    at_floor = next(
        (r["step"] for r in history if r.get("sigma", floor + 1) <= floor * (1 + 1e-6)), None
    )
    val = [r for r in history if "val_loss" in r]
    return {
        "model": name,
        "seed": seed,
        "profile": cfg.profile,
        "steps": cfg.train.steps,
        "batch_size": cfg.train.batch_size,
        "points": cfg.model.points,
        "train_objects": len(train_objs),
        "train_views": sum(len(v) for v in train_objs),
        "views_left_out": {"train": dropped, "val": val_dropped},
        "seconds": round(seconds, 1),
        "seconds_per_step": round(seconds / max(1, cfg.train.steps), 4),
        "final": {k: v for k, v in last.items() if k != "step" and not k.startswith("val_")},
        "val": {k: v for k, v in (val[-1] if val else {}).items() if k.startswith("val_")},
        "val_loss": [[r["step"], r["val_loss"]] for r in val],
        "sigma": [[r["step"], r["sigma"]] for r in history if "sigma" in r],
        "sigma_floor_step": at_floor,
    }
