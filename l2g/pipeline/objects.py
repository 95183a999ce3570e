"""The objects stage: the procedural set, the external meshes in their resting poses, and a
user's meshes (`l2g-exp data import`), through one path: validation, convex decomposition,
resting poses, URDFs; and the objects report."""

from __future__ import annotations

import hashlib
import time
from collections import Counter, defaultdict
from dataclasses import asdict
from pathlib import Path

import numpy as np

from l2g.config import (
    ExternalObjectsConfig,
    SyntheticObjectsConfig,
)
from l2g.data.dataset import DataSet
from l2g.pipeline.common import (
    _cached_meta,
    _files_sha,
    _key,
    _write_meta,
    read_timing,
    timing_folder,
    write_timing,
)
from l2g.workers.pool import object_rng, run_all


def _synthetic_object(task: tuple[str, dict, SyntheticObjectsConfig, str]) -> dict:
    from l2g.data.objects.build import write_object
    from l2g.data.objects.checks import MeshError, graspable_width
    from l2g.data.objects.procedural import generate

    root, spec, cfg, key = task
    ds = DataSet(Path(root))
    cached = _cached_meta(ds, spec["id"], key)
    if cached is not None:
        return cached
    start = time.perf_counter()
    rng = np.random.default_rng(spec["seed"])
    meta = {
        "id": spec["id"],
        "category": spec["category"],
        "split": spec["split"],
        "source": "procedural",
        "stage_hash": key,
    }
    try:
        obj = generate(spec["category"], rng, spec["split"])
        fields = write_object(ds.root, spec["id"], obj.mesh, obj.parts, density=cfg.density)
        meta.update(
            fields,
            mesh_sha=_files_sha(ds, spec["id"]),
            params=obj.params,
            graspable=bool(graspable_width(obj.mesh)),
        )
    except MeshError as err:
        meta["skipped"] = str(err)
    write_timing(ds, "objects", spec["id"], seconds=time.perf_counter() - start)
    _write_meta(ds, meta)
    return meta


def build_synthetic(
    cfg: SyntheticObjectsConfig, root: Path, workers: int, progress: bool = True
) -> dict:
    """The procedural set: meshes, collision parts, URDFs and the manifest under `root`."""
    from l2g.data.objects.build import nearest_training_distance
    from l2g.data.objects.procedural import make_procedural_specs

    ds = DataSet(Path(root))
    counts = {"train": cfg.train, "val": cfg.val, "test": cfg.test}
    specs = [s for s in make_procedural_specs(counts, cfg.seed) if s["category"] in cfg.categories]
    key = _key("objects", cfg)
    tasks = [(str(ds.root), spec, cfg, key) for spec in specs]
    metas = run_all(_synthetic_object, tasks, workers, desc=f"objects {ds.name}", progress=progress)
    _prune(ds, {m["id"] for m in metas})
    objects = [m for m in metas if "skipped" not in m]
    distances = _test_to_train_distances(ds, objects, nearest_training_distance)
    for obj in objects:
        if obj["id"] in distances:
            obj["nearest_train_chamfer_mm"] = distances[obj["id"]]
    return _finish_objects(ds, "procedural", metas, objects, asdict(cfg))


def _test_to_train_distances(ds: DataSet, objects: list[dict], fn) -> dict[str, float]:
    import trimesh

    train = [o for o in objects if o["split"] == "train"]
    test = [o for o in objects if o["split"] == "test"]
    if not train or not test:
        return {}
    load = lambda o: trimesh.load(ds.mesh(o["id"]), force="mesh", process=False)  # noqa: E731
    dists = fn([load(o) for o in test], [load(o) for o in train])
    return {o["id"]: round(1000.0 * float(d), 3) for o, d in zip(test, dists, strict=False)}


def _rest_and_write(
    ds: DataSet,
    base: str,
    category: str,
    source: str,
    mesh,
    parts,
    rng: np.random.Generator,
    cfg: ExternalObjectsConfig,
    key: str,
    extra: dict,
    start: float,
    require_graspable: bool = False,
) -> list[dict]:
    """Drop a mesh into its stable resting poses and write each pose as one object
    `<base>-p<k>` (split "test"); a MeshError or a Qhull failure (a degenerate hull) becomes
    one skipped entry with the reason. With require_graspable, a pose the gripper cannot
    close on (l2g.data.objects.checks.graspable_width: too big, or too small to reach 10 mm above
    the table) is a skipped entry of its own. `start` is when the work on this mesh began
    (perf_counter), for the timing report."""
    from scipy.spatial import QhullError

    from l2g.data.objects.build import write_object
    from l2g.data.objects.checks import GRIPPER_MAX_WIDTH, MeshError, graspable_width
    from l2g.data.objects.resting import place_resting, resting_poses

    head = {"category": category, "split": "test", "source": source, "stage_hash": key, **extra}
    metas = []
    try:
        poses = resting_poses(
            mesh,
            parts,
            n_drops=cfg.drops,
            rng=rng,
            density=cfg.drop_density,
            max_poses=cfg.max_poses,
        )
        for k, (rotation, frequency) in enumerate(poses):
            obj_id = f"{base}-p{k}"
            placed_mesh, placed_parts = place_resting(mesh, parts, rotation)
            graspable = bool(graspable_width(placed_mesh))
            if require_graspable and not graspable:
                extents = ", ".join(f"{1000 * e:.0f}" for e in placed_mesh.extents)
                reason = (
                    f"{source}: resting pose {k} ({extents} mm) has no horizontal antipodal "
                    f"width of 2-{1000 * GRIPPER_MAX_WIDTH:.0f} mm at least 10 mm above the "
                    "table: too big or too small for the gripper"
                )
                metas.append({"id": obj_id, **head, "skipped": reason})
                continue
            fields = write_object(ds.root, obj_id, placed_mesh, placed_parts, density=cfg.density)
            metas.append(
                {
                    "id": obj_id,
                    **head,
                    **fields,
                    "mesh_sha": _files_sha(ds, obj_id),
                    "resting_pose": np.asarray(rotation).round(6).tolist(),
                    "pose_frequency": float(frequency),
                    "graspable": graspable,
                }
            )
    except MeshError as err:
        metas = [{"id": f"{base}-p0", **head, "skipped": str(err)}]
    except QhullError as err:
        reason = f"{source}: a degenerate convex hull ({str(err).splitlines()[0]})"
        metas = [{"id": f"{base}-p0", **head, "skipped": reason}]
    seconds = time.perf_counter() - start
    for meta in metas:
        write_timing(ds, "objects", meta["id"], seconds=seconds)
        _write_meta(ds, meta)
    return metas


def _skipped(
    ds: DataSet, obj_id: str, category: str, source: str, key: str, err: Exception | str
) -> dict:
    """The manifest entry of a mesh that was skipped, with the reason."""
    meta = {
        "id": obj_id,
        "category": category,
        "split": "test",
        "source": source,
        "stage_hash": key,
        "skipped": str(err),
    }
    write_timing(ds, "objects", obj_id, seconds=0.0)
    _write_meta(ds, meta)
    return meta


def _cached_group(ds: DataSet, base: str, max_poses: int, key: str) -> list[dict] | None:
    cached = [_cached_meta(ds, f"{base}-p{k}", key) for k in range(max_poses)]
    return [m for m in cached if m is not None] if cached[0] is not None else None


def _external_source(task: tuple[str, dict, ExternalObjectsConfig, str]) -> list[dict]:
    from l2g.data.objects.checks import MeshError
    from l2g.data.objects.external import load_external

    root, source, cfg, key = task
    ds = DataSet(Path(root))
    cached = _cached_group(ds, source["id"], cfg.max_poses, key)
    if cached is not None:
        return cached
    start = time.perf_counter()
    rng = np.random.default_rng(source["seed"])
    category = source["name"] if source["kind"] == "household" else "blob"
    origin = f"pybullet_data/{source['visual'] or source['pieces']}"
    try:
        mesh, parts = load_external(source, rng)
    except MeshError as err:
        return [_skipped(ds, f"{source['id']}-p0", category, origin, key, err)]
    return _rest_and_write(
        ds,
        source["id"],
        category,
        origin,
        mesh,
        parts,
        rng,
        cfg,
        key,
        {"largest_side_mm": round(1000 * float(mesh.extents.max()), 2)},
        start,
    )


def build_external(
    cfg: ExternalObjectsConfig, root: Path, workers: int, progress: bool = True
) -> dict:
    """The external unseen set: pybullet_data meshes in their stable resting poses."""
    from l2g.data.objects.external import list_external_sources

    ds = DataSet(Path(root))
    key = _key("objects", cfg)
    sources = list_external_sources(cfg.count, cfg.seed)
    tasks = [(str(ds.root), src, cfg, key) for src in sources]
    results = run_all(
        _external_source, tasks, workers, desc=f"objects {ds.name}", progress=progress
    )
    metas = [m for group in results for m in group]
    _prune(ds, {m["id"] for m in metas})
    objects = [m for m in metas if "skipped" not in m]
    return _finish_objects(ds, "external", metas, objects, asdict(cfg))


def _user_mesh(task: tuple[str, str, float | None, ExternalObjectsConfig, str]) -> list[dict]:
    from scipy.spatial import QhullError

    from l2g.data.objects.checks import MeshError
    from l2g.data.objects.collision import convex_decomposition
    from l2g.data.objects.importer import load_user_mesh

    root, path, scale, cfg, key = task
    ds = DataSet(Path(root))
    base = Path(path).stem
    digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]
    key = f"{key}-{digest}"  # a changed file is a new object, though its name is the same
    cached = _cached_group(ds, base, cfg.max_poses, key)
    if cached is not None:
        return cached
    start = time.perf_counter()
    rng = object_rng(cfg.seed, base)
    try:
        mesh = load_user_mesh(path, scale=scale, require_watertight=True)
        parts = convex_decomposition(mesh, seed=cfg.seed)
    except MeshError as err:
        return [_skipped(ds, f"{base}-p0", "user", str(path), key, err)]
    except QhullError as err:  # a part CoACD returned is flat
        reason = f"{path}: no convex decomposition ({str(err).splitlines()[0]})"
        return [_skipped(ds, f"{base}-p0", "user", str(path), key, reason)]
    return _rest_and_write(
        ds,
        base,
        "user",
        str(path),
        mesh,
        parts,
        rng,
        cfg,
        key,
        {"scale": scale, "content_sha": digest},
        start,
        require_graspable=True,
    )


MESH_SUFFIXES = (".obj", ".stl", ".ply")


def import_meshes(
    mesh_dir: Path,
    root: Path,
    cfg: ExternalObjectsConfig,
    scale: float | None,
    workers: int,
    progress: bool = True,
) -> dict:
    """A directory of a user's meshes (.obj, .stl, .ply; metres unless `scale` is given)
    as a data set, through the same path as the external set: validation, convex
    decomposition, resting poses, URDFs. Render and annotate it like any other set."""
    mesh_dir = Path(mesh_dir)
    if not mesh_dir.is_dir():
        raise ValueError(f"{mesh_dir}: not a directory")
    paths = sorted(p for p in mesh_dir.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
    if not paths:
        raise ValueError(f"{mesh_dir}: no .obj, .stl or .ply meshes")
    stems = [p.stem for p in paths]
    if len(set(stems)) != len(stems):
        raise ValueError(f"{mesh_dir}: two meshes share a file name stem; ids must be unique")
    ds = DataSet(Path(root))
    key = _key("objects", cfg, f"scale{scale}")
    tasks = [(str(ds.root), str(p), scale, cfg, key) for p in paths]
    results = run_all(_user_mesh, tasks, workers, desc=f"import {ds.name}", progress=progress)
    metas = [m for group in results for m in group]
    _prune(ds, {m["id"] for m in metas})
    objects = [m for m in metas if "skipped" not in m]
    return _finish_objects(ds, "user", metas, objects, {**asdict(cfg), "scale": scale})


def _prune(ds: DataSet, keep: set[str]) -> None:
    """Remove per-object files of objects no longer in the set (e.g. fewer per category)."""
    for folder, suffix in (
        (ds.root / "meta", ".json"),
        (timing_folder(ds, "objects"), ".json"),
        (ds.root / "meshes", ".obj"),
        (ds.root / "collision", ".obj"),
        (ds.root / "urdf", ".urdf"),
    ):
        if folder.exists():
            for path in folder.glob(f"*{suffix}"):
                if path.name[: -len(suffix)] not in keep:
                    path.unlink()


def _finish_objects(
    ds: DataSet, kind: str, metas: list[dict], objects: list[dict], cfg: dict
) -> dict:
    skipped = [
        {"id": m["id"], "source": m.get("source"), "reason": m["skipped"]}
        for m in metas
        if "skipped" in m
    ]
    # code hashes stay out of the manifest (timings are under timings/): it is then the same
    # for the same objects, and the stages downstream of it do not rerun when rebuilt unchanged
    timeless = [{k: v for k, v in o.items() if k != "stage_hash"} for o in objects]
    ds.write_manifest(
        {"set": ds.name, "kind": kind, "config": cfg, "objects": timeless, "skipped": skipped}
    )
    report = objects_report(ds)
    seconds = [read_timing(ds, "objects", o["id"], "seconds") for o in objects]
    known = [s for s in seconds if s is not None]
    report["seconds_per_object"] = round(float(np.mean(known)), 3) if known else None
    return report


def objects_report(ds: DataSet) -> dict:
    """Per category: objects per split, worst Hausdorff, share without a graspable width,
    test-to-train Chamfer distances; plus what was skipped and why."""
    manifest = ds.read_manifest()
    by_cat: dict[str, list[dict]] = defaultdict(list)
    for obj in manifest["objects"]:
        by_cat[obj["category"]].append(obj)
    cats = {}
    for cat, objs in sorted(by_cat.items()):
        haus = [o["hausdorff_mm"] for o in objs if o.get("hausdorff_mm") is not None]
        chamfer = [o["nearest_train_chamfer_mm"] for o in objs if "nearest_train_chamfer_mm" in o]
        cats[cat] = {
            "splits": dict(Counter(o["split"] for o in objs)),
            "hausdorff_mm_max": max(haus) if haus else None,
            "hausdorff_mm_mean": round(float(np.mean(haus)), 3) if haus else None,
            "no_graspable_width": sum(not o["graspable"] for o in objs),
            "test_nearest_train_chamfer_mm": chamfer,
            "parts_mean": round(float(np.mean([o["n_parts"] for o in objs])), 2),
        }
    objs = manifest["objects"]
    return {
        "set": ds.name,
        "objects": len(objs),
        "skipped": manifest["skipped"],
        "no_graspable_width_share": round(
            sum(not o["graspable"] for o in objs) / max(1, len(objs)), 4
        ),
        "hausdorff_mm_max": max((o.get("hausdorff_mm") or 0.0 for o in objs), default=None),
        "categories": cats,
    }
