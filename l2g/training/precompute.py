"""What training computes once per view and keeps: PointNet++'s sampling and grouping
indices of a fixed cloud, a frozen DeCo encoder's features, GPNet's labelled proposals;
cached under data/cache/, one file per kind and settings, keyed per view by its content
(`cached`)."""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from l2g.data.dataset import view_rng
from l2g.io import atomic_path
from l2g.models.gpnet_proposals import GPNetConfig, Proposals, ProposalTargets
from l2g.models.gpnet_targets import ViewCandidates, view_candidates
from l2g.models.l2g_net import L2GNet
from l2g.models.pointnet2 import PointNet2Indices
from l2g.training.examples import _SCALE, ViewExample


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
            torch.from_numpy(ex.cls_c1) * scale,
            torch.from_numpy(ex.cls_c2) * scale,
            torch.from_numpy(ex.cls_cos),
            torch.from_numpy(ex.cls_label),
            torch.from_numpy(ex.cls_candidate),
            cfg,
            view_rng(seed, ex.obj_id, ex.view),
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
    from l2g.tracking.tracker import params_hash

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
