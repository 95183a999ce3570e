"""Training examples and batches: a rendered view of a training object as the network's input
and ground truth (`view_example`), the schedule of views (`batch_schedule`), and the batches
of L2G (`collate`) and GPNet (`gpnet_collate`) with their per-step draws. l2g/training/train.py's
docstring says what an example holds and how the draws are seeded."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor

from l2g.config import TrainConfig
from l2g.data.dataset import DataSet, fraction_subset, model_cloud, read_npz, view_points, view_rng
from l2g.data.render import visible_contacts
from l2g.grasp import ordered_to_canonical_cos
from l2g.models.geometry import NORMALISE
from l2g.models.gpnet import GPNet
from l2g.models.gpnet_proposals import GPNetConfig
from l2g.models.gpnet_targets import ViewCandidates, collate_targets, sample_targets
from l2g.models.pointnet2 import PointNet2Indices, farthest_point_sample_np

_SCALE = np.asarray(NORMALISE, dtype=np.float32)


@dataclass
class ViewExample:
    """One training view, normalised frame. cloud (N, 3); targets (T, 3); pos_c1, pos_c2
    (P, 3), pos_cos (P,); cls_c1, cls_c2 (Q, 3), cls_cos (Q,), cls_label (Q,) bool;
    cls_candidate (Q,) int64: the annotated candidate each classifier entry is (an entry per
    visible contact order, so a candidate may be two)."""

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
    cls_candidate: np.ndarray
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
        cls_candidate=first.astype(np.int64),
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
    `l2g.data.dataset.fraction_subset(objects, fraction, data_seed)`."""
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
    part: slice = slice(None),
) -> dict[str, Any]:
    """Tensors on `device` for `L2GNet.forward_train` and `l2g_loss`; nn_: the network's
    neighbourhood size. The ablation variants without a learned sampler get their `m`
    training contacts here ("contacts", (B, m) long): fps the farthest points from a random
    start, no_sample a random subset of the cloud's points (each step a new draw, so the
    regression sees every point over the run). part: the examples of `batch` the tensors
    hold (a process's share of a data-parallel step); the draws are made for all of them in
    order, so that each example gets the draw it gets in the whole batch."""
    contacts = None
    if variant == "fps":
        starts = rng.integers(0, len(batch[0].cloud), size=len(batch))[part]
        contacts = np.stack(
            [
                farthest_point_sample_np(ex.cloud, m, int(s))
                for ex, s in zip(batch[part], starts, strict=True)
            ]
        )
    elif variant == "no_sample":
        every = [rng.choice(len(ex.cloud), size=m, replace=False) for ex in batch]
        contacts = np.stack(every[part])
    draws = [
        classifier_draw(ex, cfg.classifier_grasps, cfg.classifier_positive, rng) for ex in batch
    ][part]
    batch = batch[part]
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
    part: slice = slice(None),
) -> dict[str, Any]:
    """GPNet's batch: each view's draw of proposals and grasp samples (`sample_targets`, a
    generator seeded from rng), padded (`collate_targets`), with the clouds, indices and
    precomputed features as `collate`'s. part: as `collate`'s (every view's draw is made, in
    order, from the one generator; the batch holds those of `part`)."""
    generator = torch.Generator().manual_seed(int(rng.integers(0, 2**62)))
    scale = torch.as_tensor(_SCALE)
    views = []
    for ex in batch:
        if ex.gpnet is None:
            raise ValueError(f"{ex.obj_id} view {ex.view}: GPNet's proposals were not prepared")
        views.append(sample_targets(torch.from_numpy(ex.cloud) * scale, ex.gpnet, cfg, generator))

    batch, views = batch[part], views[part]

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
    part: slice = slice(None),
) -> dict[str, Any]:
    """The batch the network's step takes (`collate` for L2G, `gpnet_collate` for GPNet),
    of the examples `part` of `batch` with the draws they get in the whole batch."""
    if isinstance(net, GPNet):
        return gpnet_collate(batch, net.cfg, rng, device, part)
    return collate(batch, cfg, rng, device, net.cfg.nn, net.cfg.variant, net.cfg.m, part)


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
