"""What training computes once per view and keeps: PointNet++'s sampling and grouping
indices of a fixed cloud, a frozen DeCo encoder's features, GPNet's labelled proposals;
cached under data/cache/, one file per kind and settings, keyed per view by its content, each
entry with a digest of what it holds, checked as it is read (`cached`)."""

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


CACHE_FORMAT = 2  # {"format", "entries": {key: packed}, "digests": {key: content digest}}


def entry_digest(value: Any) -> str:
    """A digest of a packed cache entry's content: its structure, the dtype, shape and bytes
    of every tensor (a flipped byte in a file changes it)."""
    digest = hashlib.sha256()

    def walk(v: Any) -> None:
        if isinstance(v, torch.Tensor):
            t = v.detach().cpu().contiguous()
            digest.update(f"T{t.dtype}{tuple(t.shape)}".encode())
            digest.update(t.view(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
        elif isinstance(v, dict):
            digest.update(b"D")
            for k in sorted(v):
                digest.update(repr(k).encode())
                walk(v[k])
        elif isinstance(v, (tuple, list)):
            digest.update(f"L{len(v)}".encode())
            for x in v:
                walk(x)
        else:
            digest.update(repr(v).encode())

    walk(value)
    return digest.hexdigest()[:32]


def _read_cache(path: Path) -> tuple[dict[str, Any], dict[str, str]]:
    """The entries and digests of a cache file; none where it is missing, does not load
    (truncated, random bytes, a flipped byte in its index) or is of another format."""
    if not path.is_file():
        return {}, {}
    try:
        # memory-mapped: a run reads the pages of its own views only (GPNet's proposals
        # cache is ~2 GB: 7 s to read whole, 0.3 s mapped)
        stored = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
        if stored.get("format") != CACHE_FORMAT:
            return {}, {}
        entries, digests = stored["entries"], stored["digests"]
        if isinstance(entries, dict) and isinstance(digests, dict):
            return entries, digests
    except Exception:
        pass
    return {}, {}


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
    Returns how many were computed. Each entry carries a digest of its content, checked as
    it is read: a file that does not load is recomputed whole, an entry whose bytes changed
    (a flipped byte mid-file) is recomputed, never trained on."""
    from l2g.tracking.tracker import params_hash

    if folder is None:
        compute(list(examples))
        return len(examples)
    path = Path(folder) / f"{attribute}-{params_hash({'settings': settings})}.pt"
    entries, digests = _read_cache(path)
    keys = [example_digest(ex, *inputs(ex)) for ex in examples]
    todo = []
    for ex, key in zip(examples, keys, strict=True):
        entry = entries.get(key)
        if entry is not None and digests.get(key) == entry_digest(entry):
            setattr(ex, attribute, _unpack(entry))
        else:
            todo.append((ex, key))
    if todo:
        compute([ex for ex, _ in todo])
        fresh = {key: _pack(getattr(ex, attribute)) for ex, key in todo}
        entries = {**entries, **fresh}
        digests = {**digests, **{key: entry_digest(value) for key, value in fresh.items()}}
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            torch.save({"format": CACHE_FORMAT, "entries": entries, "digests": digests}, tmp)
    return len(todo)


def state_digest(module: torch.nn.Module) -> str:
    """A digest of a module's weights (the frozen encoder a features cache belongs to)."""
    digest = hashlib.sha256()
    for name, tensor in sorted(module.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:24]
