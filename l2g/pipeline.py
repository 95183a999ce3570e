"""One function per data stage: (config, paths) -> outputs written.

The DVC stages (stages/*.py) and the CLI (`l2g-exp data ...`) call these same functions.
Each stage works object by object in worker processes, writes every file atomically and
tags it with the hash of what made it, so an interrupted stage resumes where it stopped
and a rerun with unchanged inputs redoes nothing.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections import Counter, defaultdict
from dataclasses import asdict
from pathlib import Path

import numpy as np

from l2g.config import (
    AnnotateConfig,
    Config,
    ExternalObjectsConfig,
    RenderConfig,
    SyntheticObjectsConfig,
    stage_hash,
)
from l2g.dataset import DataSet, is_up_to_date, read_npz, view_points
from l2g.io import source_hash, write_json, write_npz, write_text
from l2g.sim import OUTCOME_NAMES
from l2g.tracking import git_commit
from l2g.workers import object_rng, run_all

# The library code each stage's outputs depend on (as dvc.yaml's deps): part of the hash
# that per-object files carry, so a change of code redoes them rather than resuming.
STAGE_CODE = {
    "objects": ("objects", "io.py"),
    "render": ("render.py",),
    "annotate": ("annotate.py", "grasp.py", "sim"),
}


# The layout of each stage's per-object files: bump when what a file holds changes, so
# files of the old layout are redone rather than resumed.
FILE_FORMAT = {"objects": 1, "render": 2, "annotate": 1}


def code_hash(stage: str) -> str:
    return source_hash(*STAGE_CODE[stage])


def _key(stage: str, *parts: object) -> str:
    """The hash per-object files of `stage` carry: config sections, inputs, code."""
    config = [p for p in parts if not isinstance(p, str)]
    inputs = "".join(p for p in parts if isinstance(p, str))
    return f"{stage_hash(*config)}-{inputs}-{code_hash(stage)}-v{FILE_FORMAT[stage]}"


# ---------------------------------------------------------------- objects


def _meta_path(ds: DataSet, obj_id: str) -> Path:
    return ds.root / "meta" / f"{obj_id}.json"


def _cached_meta(ds: DataSet, obj_id: str, key: str) -> dict | None:
    path = _meta_path(ds, obj_id)
    if not path.exists():
        return None
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    files_ok = all(p.exists() for p in (ds.mesh(obj_id), ds.collision(obj_id), ds.urdf(obj_id)))
    return meta if meta.get("stage_hash") == key and files_ok else None


def _files_sha(ds: DataSet, obj_id: str) -> str:
    """Hash of an object's mesh and collision model: later stages redo an object when it changes."""
    digest = hashlib.sha256()
    for path in (ds.mesh(obj_id), ds.collision(obj_id)):
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _write_meta(ds: DataSet, meta: dict) -> None:
    write_json(_meta_path(ds, meta["id"]), meta)


def _synthetic_object(task: tuple[str, dict, SyntheticObjectsConfig, str]) -> dict:
    from l2g.objects.build import write_object
    from l2g.objects.checks import MeshError, graspable_width
    from l2g.objects.procedural import generate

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
    meta["seconds"] = round(time.perf_counter() - start, 3)
    _write_meta(ds, meta)
    return meta


def build_synthetic(
    cfg: SyntheticObjectsConfig, root: Path, workers: int, progress: bool = True
) -> dict:
    """The procedural set: meshes, collision parts, URDFs and the manifest under `root`."""
    from l2g.objects.build import nearest_training_distance
    from l2g.objects.procedural import make_procedural_specs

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
) -> list[dict]:
    """Drop a mesh into its stable resting poses and write each pose as one object
    `<base>-p<k>` (split "test"); a MeshError becomes one skipped entry with the reason.
    `start` is when the work on this mesh began (perf_counter), for the timing report."""
    from l2g.objects.build import write_object
    from l2g.objects.checks import MeshError, graspable_width
    from l2g.objects.resting import place_resting, resting_poses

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
            fields = write_object(ds.root, obj_id, placed_mesh, placed_parts, density=cfg.density)
            metas.append(
                {
                    "id": obj_id,
                    **head,
                    **fields,
                    "mesh_sha": _files_sha(ds, obj_id),
                    "resting_pose": np.asarray(rotation).round(6).tolist(),
                    "pose_frequency": float(frequency),
                    "graspable": bool(graspable_width(placed_mesh)),
                }
            )
    except MeshError as err:
        metas = [{"id": f"{base}-p0", **head, "skipped": str(err)}]
    seconds = round(time.perf_counter() - start, 3)
    for meta in metas:
        meta["seconds"] = seconds
        _write_meta(ds, meta)
    return metas


def _skipped(
    ds: DataSet, obj_id: str, category: str, source: str, key: str, err: Exception
) -> dict:
    """The manifest entry of a mesh that was skipped, with the reason."""
    meta = {
        "id": obj_id,
        "category": category,
        "split": "test",
        "source": source,
        "stage_hash": key,
        "skipped": str(err),
        "seconds": 0.0,
    }
    _write_meta(ds, meta)
    return meta


def _cached_group(ds: DataSet, base: str, max_poses: int, key: str) -> list[dict] | None:
    cached = [_cached_meta(ds, f"{base}-p{k}", key) for k in range(max_poses)]
    return [m for m in cached if m is not None] if cached[0] is not None else None


def _external_source(task: tuple[str, dict, ExternalObjectsConfig, str]) -> list[dict]:
    from l2g.objects.checks import MeshError
    from l2g.objects.external import load_external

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
    from l2g.objects.external import list_external_sources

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
    from l2g.objects.checks import MeshError
    from l2g.objects.collision import convex_decomposition
    from l2g.objects.importer import load_user_mesh

    root, path, scale, cfg, key = task
    ds = DataSet(Path(root))
    base = Path(path).stem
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
        {"scale": scale},
        start,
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
    for sub, suffix in (
        ("meta", ".json"),
        ("meshes", ".obj"),
        ("collision", ".obj"),
        ("urdf", ".urdf"),
    ):
        folder = ds.root / sub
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
    # timings and code hashes stay out of the manifest: it is then the same for the same
    # objects, and the stages downstream of it do not rerun when they are rebuilt unchanged
    timeless = [{k: v for k, v in o.items() if k not in ("seconds", "stage_hash")} for o in objects]
    ds.write_manifest(
        {"set": ds.name, "kind": kind, "config": cfg, "objects": timeless, "skipped": skipped}
    )
    report = objects_report(ds)
    report["seconds_per_object"] = (
        round(float(np.mean([o["seconds"] for o in objects])), 3) if objects else None
    )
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


# ---------------------------------------------------------------- render


def _render_object(task: tuple[str, dict, RenderConfig, str]) -> dict:
    import trimesh

    from l2g.render import Intrinsics, render_views

    root, obj, cfg, key = task
    ds = DataSet(Path(root))
    path = ds.views(obj["id"])
    cached = is_up_to_date(path, key)
    if cached:
        views = read_npz(path, ("offsets", "ms_per_view"))
        return {
            "id": obj["id"],
            "cached": True,
            "ms_per_view": float(views["ms_per_view"]),
            "points": np.diff(views["offsets"]).tolist(),
        }
    mesh = trimesh.load(ds.mesh(obj["id"]), force="mesh", process=False)
    start = time.perf_counter()
    views = render_views(
        mesh,
        cfg.views,
        object_rng(cfg.seed, obj["id"]),
        Intrinsics.from_fov(cfg.width, cfg.height, cfg.fov_y_deg),
        elevation_deg=cfg.elevation_deg,
        distance=cfg.distance,
        noise_std=cfg.noise_std,
    )
    ms_per_view = 1000.0 * (time.perf_counter() - start) / cfg.views
    write_npz(path, **views, ms_per_view=np.array(ms_per_view), stage_hash=np.array(key))
    return {
        "id": obj["id"],
        "cached": False,
        "ms_per_view": ms_per_view,
        "points": np.diff(views["offsets"]).tolist(),
    }


def render_set(cfg: RenderConfig, root: Path, workers: int, progress: bool = True) -> dict:
    """V partial views per object by ray casting; data/<set>/views/<id>.npz."""
    ds = DataSet(Path(root))
    manifest = ds.read_manifest()
    tasks = [
        (str(ds.root), o, cfg, _key("render", cfg, o["mesh_sha"])) for o in manifest["objects"]
    ]
    results = run_all(_render_object, tasks, workers, desc=f"render {ds.name}", progress=progress)
    _prune_folder(ds.root / "views", {o["id"] for o in manifest["objects"]}, ".npz")
    fresh = [r for r in results if not r["cached"]]
    points = [p for r in results for p in r["points"]]
    return {
        "set": ds.name,
        "objects": len(results),
        "views": len(results) * cfg.views,
        "rendered_now": len(fresh),
        "ms_per_view": round(float(np.mean([r["ms_per_view"] for r in results])), 2)
        if results
        else None,
        "points_per_view": {
            "min": int(min(points)),
            "median": float(np.median(points)),
            "max": int(max(points)),
        }
        if points
        else None,
    }


def _prune_folder(folder: Path, keep: set[str], suffix: str) -> None:
    if folder.exists():
        for path in folder.glob(f"*{suffix}"):
            if path.name[: -len(suffix)] not in keep:
                path.unlink()


# ---------------------------------------------------------------- annotate


def _annotate_object(task: tuple[str, dict, AnnotateConfig, str]) -> dict:
    import trimesh

    from l2g.annotate import annotate_candidates
    from l2g.sim.trial import GraspSimulator

    root, obj, cfg, key = task
    ds = DataSet(Path(root))
    path = ds.grasps(obj["id"])
    if not is_up_to_date(path, key):
        mesh = trimesh.load(ds.mesh(obj["id"]), force="mesh", process=False)
        rng = object_rng(cfg.seed, obj["id"])
        cand = annotate_candidates(
            mesh,
            n_candidates=cfg.candidates,
            n_angles=cfg.angles,
            rng=rng,
            mu=cfg.mu,
            max_width=cfg.max_width,
            enclosing_share=cfg.enclosing_share,
        )
        start = time.perf_counter()
        sim = GraspSimulator(ds.urdf(obj["id"]), mode=cfg.sim_mode)
        outcome = sim.run(cand["centres"], cand["quats_wxyz"]).astype(np.int8)
        sim.close()
        seconds = time.perf_counter() - start
        write_npz(
            path,
            contacts=cand["contacts"],
            cos=cand["cos"],
            centres=cand["centres"],
            quats_wxyz=cand["quats_wxyz"],
            widths=cand["widths"],
            success=outcome == 0,
            outcome=outcome,
            sim_seconds=np.array(seconds),
            stage_hash=np.array(key),
        )
    return _annotation_summary(ds, obj)


def _annotation_summary(ds: DataSet, obj: dict) -> dict:
    """Outcome histogram, and the positive contacts visible in each view (within 3.5 mm)."""
    from l2g.render import visible_contacts

    grasps = read_npz(ds.grasps(obj["id"]), ("outcome", "contacts", "success"))
    summary = {
        "id": obj["id"],
        "category": obj["category"],
        "outcomes": np.bincount(grasps["outcome"], minlength=7).tolist(),
        "sim_seconds": float(grasps["sim_seconds"]),
    }
    views_path = ds.views(obj["id"])
    if views_path.exists():
        views = read_npz(views_path, ("points", "offsets"))
        positives = grasps["contacts"][grasps["success"]]
        summary["visible_positive_contacts"] = [
            int(visible_contacts(view_points(views, v), positives).all(axis=1).sum())
            for v in range(len(views["offsets"]) - 1)
        ]
    return summary


def annotate_set(cfg: AnnotateConfig, root: Path, workers: int, progress: bool = True) -> dict:
    """Antipodal candidates per object, each labelled by the simulator;
    data/<set>/grasps/<id>.npz and a report of outcomes per category."""
    ds = DataSet(Path(root))
    manifest = ds.read_manifest()
    tasks = [
        (str(ds.root), o, cfg, _key("annotate", cfg, o["mesh_sha"])) for o in manifest["objects"]
    ]
    results = run_all(
        _annotate_object, tasks, workers, desc=f"annotate {ds.name}", progress=progress
    )
    _prune_folder(ds.root / "grasps", {o["id"] for o in manifest["objects"]}, ".npz")
    return annotation_report(ds.name, results)


def annotation_report(name: str, results: list[dict]) -> dict:
    def block(rows: list[dict]) -> dict:
        hist = np.sum([r["outcomes"] for r in rows], axis=0)
        total = int(hist.sum())
        visible = [v for r in rows for v in r.get("visible_positive_contacts", [])]
        return {
            "objects": len(rows),
            "grasps": total,
            "positive_rate": round(float(hist[0]) / max(1, total), 4),
            "outcomes": {k: int(n) for k, n in zip(OUTCOME_NAMES, hist, strict=False)},
            "objects_without_positive": sum(r["outcomes"][0] == 0 for r in rows),
            "visible_positive_grasps_per_view": {
                "min": int(min(visible)),
                "median": float(np.median(visible)),
                "max": int(max(visible)),
                "views_with_none": sum(v == 0 for v in visible),
            }
            if visible
            else None,
        }

    by_cat: dict[str, list[dict]] = defaultdict(list)
    for r in results:
        by_cat[r["category"]].append(r)
    sim_seconds = sum(r["sim_seconds"] for r in results)
    total = block(results) if results else {}
    return {
        "set": name,
        **total,
        "trials_per_s": round(total.get("grasps", 0) / sim_seconds, 1) if sim_seconds else None,
        "categories": {c: block(rows) for c, rows in sorted(by_cat.items())},
    }


# ---------------------------------------------------------------- stats


def data_stats(data_root: Path) -> dict:
    """Objects, views, candidates, outcome histogram and positive rate per set and category,
    read from the files of every set under `data_root`."""
    sets = {}
    for manifest_path in sorted(Path(data_root).glob("*/manifest.json")):
        ds = DataSet(manifest_path.parent)
        objects = ds.objects()
        rows, views = [], 0
        for obj in objects:
            if ds.views(obj["id"]).exists():
                views += len(read_npz(ds.views(obj["id"]), ("offsets",))["offsets"]) - 1
            if ds.grasps(obj["id"]).exists():
                rows.append(_annotation_summary(ds, obj))
        report = annotation_report(ds.name, rows) if rows else {"categories": {}}
        sets[ds.name] = {
            "objects": len(objects),
            "views": views,
            "grasps": report.get("grasps", 0),
            "positive_rate": report.get("positive_rate"),
            "outcomes": report.get("outcomes"),
            "splits": dict(Counter(o["split"] for o in objects)),
            "skipped": len(ds.read_manifest()["skipped"]),
            "categories": {
                cat: {
                    "objects": sum(o["category"] == cat for o in objects),
                    "grasps": block["grasps"],
                    "positive_rate": block["positive_rate"],
                    "outcomes": block["outcomes"],
                }
                for cat, block in report["categories"].items()
            },
        }
    return {"sets": sets}


# ---------------------------------------------------------------- stage driver

DATA_SETS = ("synthetic", "external")
DATA_STAGES = ("objects", "render", "annotate")


def run_data_stage(
    stage: str,
    set_name: str,
    config: Config,
    data_root: Path = Path("data"),
    reports_root: Path = Path("reports"),
    workers: int = 1,
    progress: bool = True,
) -> dict:
    """Run one data stage on one set and write its report to reports/data/<stage>-<set>.json.

    `objects` knows the two built-in sets (synthetic, external); `render` and `annotate`
    run on any set with a manifest, user-imported ones included.
    """
    if stage not in DATA_STAGES:
        raise ValueError(f"unknown data stage {stage!r}; expected one of {DATA_STAGES}")
    root = Path(data_root) / set_name
    start = time.perf_counter()
    if stage == "objects":
        if set_name == "synthetic":
            report = build_synthetic(config.objects.synthetic, root, workers, progress)
        elif set_name == "external":
            report = build_external(config.objects.external, root, workers, progress)
        else:
            raise ValueError(
                f"`objects` builds the sets {DATA_SETS}; import others with `l2g-exp data import`"
            )
    elif stage == "render":
        report = render_set(config.render, root, workers, progress)
    else:
        report = annotate_set(config.annotate, root, workers, progress)
    report["stage_seconds"] = round(time.perf_counter() - start, 2)
    report["workers"] = workers
    write_json(Path(reports_root) / "data" / f"{stage}-{set_name}.json", report)
    return report


def stage_main(stage: str, argv: list[str]) -> None:
    """Entry point of the DVC data stages: `python stages/<stage>.py SET` in the repo root,
    reading ./params.yaml (DVC tracks the keys each stage lists)."""
    from l2g.config import load_config
    from l2g.workers import default_workers

    if len(argv) != 1:
        raise SystemExit(f"usage: python stages/{stage}.py SET")
    config = load_config("params.yaml")
    run_data_stage(
        stage,
        argv[0],
        config,
        config.paths.data_root,
        config.paths.reports_root,
        workers=default_workers(),
    )


def data_report(data_root: Path, reports_root: Path, profile: str = "default") -> str:
    """reports/data.md: per set and category, objects, views, grasps, positive rate and the
    outcome shares, with the collision-model and split checks from the stage reports."""
    stats = data_stats(data_root)
    reports_root = Path(reports_root)
    lines = [
        "# Grasp data",
        "",
        f"Profile `{profile}`, commit `{git_commit(project_root(reports_root))}`. "
        "Written by the `data_report` stage from data/ and reports/data/*.json.",
        "",
    ]
    names = ["success", "collision_ground", "collision_object", "untouched", "fallen", "timeout"]
    for name, s in stats["sets"].items():
        objects = _read_report(reports_root / "data" / f"objects-{name}.json")
        annotate = _read_report(reports_root / "data" / f"annotate-{name}.json")
        lines += [
            f"## {name}",
            "",
            f"{s['objects']} objects {s['splits']}, {s['views']} views, {s['grasps']} "
            f"labelled candidates, positive rate {_pct(s['positive_rate'])}, "
            f"{s['skipped']} meshes skipped.",
            "",
        ]
        lines += [
            "| category | objects | grasps | positive | " + " | ".join(names[1:]) + " |",
            "|---" * (4 + len(names) - 1) + "|",
        ]
        for cat, c in s["categories"].items():
            shares = [_pct(c["outcomes"][k] / max(1, c["grasps"])) for k in names[1:]]
            lines.append(
                f"| {cat} | {c['objects']} | {c['grasps']} | {_pct(c['positive_rate'])} | "
                + " | ".join(shares)
                + " |"
            )
        lines.append("")
        if objects:
            cats = objects.get("categories", {})
            lines += [
                f"Collision models: worst Hausdorff distance to the mesh "
                f"{objects['hausdorff_mm_max']:.2f} mm (limit 2 mm); objects without a "
                f"graspable width: {_pct(objects['no_graspable_width_share'])}."
            ]
            chamfer = {
                c: v["test_nearest_train_chamfer_mm"]
                for c, v in cats.items()
                if v.get("test_nearest_train_chamfer_mm")
            }
            if chamfer:
                lines += [
                    "",
                    "Test objects' Chamfer distance to their nearest training object "
                    "(mm): "
                    + "; ".join(
                        f"{c} " + ", ".join(f"{d:.1f}" for d in v) for c, v in chamfer.items()
                    )
                    + ".",
                ]
            for skip in objects.get("skipped", []):
                lines.append(f"- skipped {skip['source']}: {skip['reason']}")
        if annotate and annotate.get("visible_positive_grasps_per_view"):
            v = annotate["visible_positive_grasps_per_view"]
            lines += [
                "",
                f"Positive grasps with both contacts visible (within 3.5 mm of a cloud "
                f"point) per view: median {v['median']:.0f}, min {v['min']}, max {v['max']}; "
                f"{v['views_with_none']} views have none.",
            ]
        lines.append("")
    text = "\n".join(lines)
    write_text(reports_root / "data.md", text)
    write_json(reports_root / "data_stats.json", stats)
    return text


def _read_report(path: Path) -> dict:
    return json.loads(path.read_text()) if path.exists() else {}


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}%"


# ---------------------------------------------------------------- models: train, evaluate, report


TEST_SETS = ("synthetic", "external")  # the synthetic set's test split; every external object


def project_root(reports_root: Path) -> Path:
    """The repository a reports folder belongs to (the MLflow store and git live there): the
    nearest folder above it with dvc.yaml or .git (a profile's reports/profiles/<name> too),
    else the folder above it."""
    from l2g.tracking import repo_root

    start = Path(reports_root).resolve()
    for folder in (start, *start.parents):
        if (folder / "dvc.yaml").exists() or (folder / ".git").exists():
            return repo_root(folder)
    return start.parent


def run_name(model: str, seed: int) -> str:
    """The name of a training run, as DVC's matrix names it: train@l2g-0 -> l2g-0."""
    return f"{model}-{seed}"


def dvc_stage_family(stage: str, model: str) -> str:
    """The DVC stage (train or evaluate) of a model: the DeCo models' are train_deco and
    evaluate_deco, which also depend on DeCo's code and weights."""
    from l2g.config import MODELS

    return f"{stage}_deco" if MODELS[model][1] == "deco" else stage


def pretrained_path(data_root: Path = Path("data")) -> Path:
    """Where the pretrain_deco stage writes DeCo's weights."""
    return Path(data_root) / "pretrain" / "deco.pt"


def pretrain_stage(
    config: Config,
    data_root: Path = Path("data"),
    reports_root: Path = Path("reports"),
    progress: bool = True,
) -> dict:
    """DeCo's self-supervised pretraining into data/pretrain/deco.pt, logged to MLflow, its
    metrics in reports/pretrain/deco.json and its curves in reports/recordings/pretrain-deco.rrd."""
    from l2g.pretrain import pretrain
    from l2g.recording import record_scalars
    from l2g.tracking import Tracker
    from l2g.build import deco_config

    tracker = Tracker(root=project_root(reports_root))
    result = pretrain(
        config.pretrain,
        deco_config(config.model),
        pretrained_path(data_root),
        tracker,
        tags={"dvc_stage": "pretrain_deco", "profile": config.profile},
        progress=progress,
    )
    report = {
        **result.report,
        "profile": config.profile,
        "mlflow_run_id": result.run_id,
        "commit": git_commit(Path.cwd()),
    }
    write_json(Path(reports_root) / "pretrain" / "deco.json", report)
    recording = Path(reports_root) / "recordings" / "pretrain-deco.rrd"
    record_scalars(recording, result.history)
    if result.run_id:
        tracker.log_artifact(result.run_id, recording, "recording")
    return report


def cache_folder(data_root: Path = Path("data")) -> Path:
    """The per-view precomputation cache of the training runs (`l2g.train.cached`)."""
    return Path(data_root) / "cache"


def train_stage(
    config: Config,
    model: str,
    seed: int,
    data_root: Path = Path("data"),
    reports_root: Path = Path("reports"),
    progress: bool = True,
) -> dict:
    """Train one (model, seed) into data/runs/<run>/checkpoint.pt (resuming an interrupted
    run), log it to MLflow, write reports/train/<run>.json and the training curves as
    reports/recordings/train-<run>.rrd."""
    from l2g.studies import main_fields

    name = run_name(model, seed)
    return _train_run(
        config,
        model,
        seed,
        name,
        main_fields(config),
        f"{dvc_stage_family('train', model)}@{name}",
        data_root,
        reports_root,
        progress,
        recording=True,
    )


def _train_run(
    config: Config,
    model: str,
    seed: int,
    name: str,
    fields: dict,
    dvc_stage: str,
    data_root: Path,
    reports_root: Path,
    progress: bool,
    recording: bool = False,
) -> dict:
    """One training run into data/runs/<name>/: MLflow (experiment fields["study"]), its
    report reports/train/<name>.json with the study fields and, with recording, the training
    curves as reports/recordings/train-<name>.rrd."""
    from l2g.config import MODELS
    from l2g.recording import record_scalars
    from l2g.tracking import Tracker
    from l2g.train import train

    tracker = Tracker(root=project_root(reports_root))
    result = train(
        config,
        model,
        seed,
        Path(data_root),
        Path(data_root) / "runs" / name,
        tracker,
        tags={"dvc_stage": dvc_stage, "study": str(fields["study"])},
        progress=progress,
        pretrained=pretrained_path(data_root) if MODELS[model][2] == "pretrained" else None,
        experiment=study_experiments(str(fields["study"]))[0],
        label=name,
        cache=cache_folder(data_root),
    )
    report = {
        **result.report,
        **fields,
        "run": name,
        "mlflow_run_id": result.run_id,
        "commit": git_commit(Path.cwd()),
    }
    write_json(Path(reports_root) / "train" / f"{name}.json", report)
    if recording:
        path = Path(reports_root) / "recordings" / f"train-{name}.rrd"
        record_scalars(path, result.history)
        if result.run_id:
            tracker.log_artifact(result.run_id, path, "recording")
    return report


def _flat_metrics(summary: dict, prefix: str) -> dict[str, float]:
    out = {}
    for name in ("sim_success", "rule_success", "rule_success_strict", "coverage"):
        for k, v in summary[name].items():
            out[f"{prefix}/{name}_{k}"] = v
    for k, v in summary["counted_as_zero"]["sim_success"].items():
        out[f"{prefix}/sim_success_zero_{k}"] = v
    out[f"{prefix}/views_without_grasps"] = summary["views_without_grasps"]
    out[f"{prefix}/score_min"] = summary.get("score_min", 0.5)
    authors = summary.get("authors_threshold")
    if authors:  # the authors' 0.5, from the same predictions
        for k, v in authors["sim_success"].items():
            out[f"{prefix}/at_0.5/sim_success_{k}"] = v
        out[f"{prefix}/at_0.5/views_without_grasps"] = authors["views_without_grasps"]
    out[f"{prefix}/random_candidate"] = summary["random_candidate"]["success"]
    if summary["inference_ms"]:
        out[f"{prefix}/inference_ms_median"] = summary["inference_ms"]["median"]
    return out


def evaluate_stage(
    config: Config,
    model: str,
    seed: int,
    data_root: Path = Path("data"),
    reports_root: Path = Path("reports"),
    workers: int = 1,
    progress: bool = True,
) -> dict[str, dict]:
    """Evaluate one trained main run on every test set (`evaluate_run`, with recordings)."""
    from l2g.studies import main_fields

    name = run_name(model, seed)
    return evaluate_run(
        config,
        model,
        seed,
        name,
        Path(data_root) / "runs" / name / "checkpoint.pt",
        main_fields(config),
        f"{dvc_stage_family('evaluate', model)}@{name}",
        TEST_SETS,
        data_root,
        reports_root,
        workers,
        progress,
        record=True,
    )


def evaluate_run(
    config: Config,
    model: str,
    seed: int,
    name: str,
    checkpoint: Path,
    fields: dict,
    dvc_stage: str,
    test_sets: tuple[str, ...],
    data_root: Path = Path("data"),
    reports_root: Path = Path("reports"),
    workers: int = 1,
    progress: bool = True,
    record: bool = False,
) -> dict[str, dict]:
    """Evaluate a checkpoint on `test_sets` (evaluate section of config): predictions per
    view under data/eval/<name>/<set>/, per-view rows there as views.json, the metrics JSON
    (with the study `fields`) as reports/metrics/<name>-<set>.json and, with record, a Rerun
    recording reports/recordings/<name>-<set>.rrd; one MLflow run in each experiment of the
    study (`study_experiments`)."""
    from l2g.config import MODELS
    from l2g.evaluate import Predictor, calibrate, evaluate_set
    from l2g.models.gpnet import GPNet
    from l2g.recording import record_predictions
    from l2g.tracking import Tracker
    from l2g.checkpoints import model_from_checkpoint
    from l2g.device import flush_denormal_arithmetic, resolve_device

    ecfg = config.evaluate
    device = resolve_device(config.train.device)
    flush_denormal_arithmetic()
    net, model_cfg, payload = model_from_checkpoint(checkpoint, model, device)
    predictor = Predictor(
        net, model_cfg, ecfg.score_min, ecfg.max_width, device, proposal_cap=ecfg.proposal_cap
    )
    calibration = None  # GPNet thresholds inside its inference, before its NMS
    if ecfg.calibrate and not isinstance(net, GPNet):
        calibration = calibrate(predictor, Path(data_root), "synthetic", ecfg)
        predictor.score_min = calibration["threshold"]
    also_at = ecfg.score_min if predictor.score_min < ecfg.score_min else None
    tracker = Tracker(root=project_root(reports_root))
    described = {
        "model": model,
        "encoder": MODELS[model][1],
        "encoder_init": MODELS[model][2],
        "seed": seed,
        **fields,
    }
    tags = {
        "stage": "evaluate",
        "dvc_stage": dvc_stage,
        **described,
        "params_hash": payload["run_hash"],
        "profile": config.profile,
    }
    run_ids = [
        tracker.start(experiment, f"evaluate-{name}", tags, {"evaluate": asdict(ecfg)})
        for experiment in study_experiments(str(fields["study"]))
    ]
    out: dict[str, dict] = {}
    for test_set in test_sets:
        summary, rows, records = evaluate_set(
            predictor,
            Path(data_root),
            test_set,
            ecfg,
            config.train.visible_radius,
            workers=workers,
            progress=progress,
            also_at=also_at,
        )
        summary = {
            **described,
            "run": name,
            **summary,
            "calibration": calibration,
            "profile": config.profile,
            "commit": git_commit(Path.cwd()),
            "device": str(device),
        }
        folder = Path(data_root) / "eval" / name / test_set
        keep = set()
        for rec in records:
            stem = f"{rec['object']}_v{rec['view']}"
            keep.add(stem)
            write_npz(
                folder / "predictions" / f"{stem}.npz",
                **{k: rec[k] for k in ("centres", "quaternions_wxyz", "widths", "scores")},
                contacts=rec["contacts"],
                cos=rec["cos"],
                sim_outcome=rec["sim_outcome"],
            )
        _prune_folder(folder / "predictions", keep, ".npz")
        write_json(folder / "views.json", rows)
        metrics_path = Path(reports_root) / "metrics" / f"{name}-{test_set}.json"
        write_json(metrics_path, summary)
        if record:
            shown = [r for r in records if r["view"] < ecfg.record_views_per_object]
            recording = Path(reports_root) / "recordings" / f"{name}-{test_set}.rrd"
            record_predictions(recording, shown, ecfg.ks)
            for run_id in run_ids:
                tracker.log_artifact(run_id, recording, "recording")
        for run_id in run_ids:
            tracker.log_metrics(run_id, _flat_metrics(summary, test_set))
            tracker.log_artifact(run_id, metrics_path, "metrics")
        out[test_set] = summary
    for run_id in run_ids:
        tracker.finish(run_id)
    return out


def study_experiments(study: str) -> tuple[str, ...]:
    """The MLflow experiments a study's runs are logged to: its own, and for the reference
    (the main run's settings at the study budget, which the ablation and the sweeps compare
    with) both of those, so that each experiment's compare view holds the whole study. A
    reference's training run is logged once, to the first (tagged study=reference)."""
    return ("ablation", "robustness") if study == "reference" else (study,)


def study_dvc_stage(key: str, seed: int) -> str:
    """The DVC stage (as its matrix names it) of a study run: ablation@fps-0, robustness_m@
    l2g-50-0, robustness_nn@l2g_deco-40-0, fractions@gpnet-0.25-0, reference@l2g-0."""
    from l2g.studies import parse_key

    run = parse_key(key)
    if run.study == "reference":
        return f"reference@{run.model}-{seed}"
    if run.study == "ablation":
        return f"ablation@{run.variant}-{seed}"
    if run.study == "fractions":
        return f"fractions@{run.model}-{run.fraction:g}-{seed}"
    swept, value = ("m", run.m) if run.m is not None else ("nn", run.nn)
    return f"robustness_{swept}@{run.model}-{value}-{seed}"


def study_stage(
    config: Config,
    key: str,
    seed: int,
    data_root: Path = Path("data"),
    reports_root: Path = Path("reports"),
    workers: int = 1,
    progress: bool = True,
) -> dict[str, dict]:
    """One run of a study (`l2g.studies`, key e.g. l2g.fps): trained into data/runs/<key>-<seed>,
    then evaluated like the main runs on the synthetic test split (`evaluate_run`); MLflow
    experiment = the study."""
    from l2g.studies import parse_key

    run = parse_key(key)
    name = run.name(seed)
    fields = run.fields(config)
    dvc_stage = study_dvc_stage(key, seed)
    _train_run(
        run.config(config), run.model, seed, name, fields, dvc_stage, data_root, reports_root,
        progress,
    )  # fmt: skip
    checkpoint = Path(data_root) / "runs" / name / "checkpoint.pt"
    return evaluate_run(
        config, run.model, seed, name, checkpoint, fields, dvc_stage, ("synthetic",),
        data_root, reports_root, workers, progress,
    )  # fmt: skip


def timing_clouds(data_root: Path, count: int) -> list[tuple[str, int, np.ndarray]]:
    """The timing study's clouds: (object, view, raw points) of the synthetic test split,
    the first view of every object, then the second of each, ... at most `count`."""
    from l2g.evaluate import test_objects

    ds, objects = test_objects(Path(data_root), "synthetic")
    views = {o["id"]: read_npz(ds.views(o["id"]), ("points", "offsets")) for o in objects}
    out: list[tuple[str, int, np.ndarray]] = []
    for v in range(max((len(x["offsets"]) - 1 for x in views.values()), default=0)):
        for o in objects:
            if len(out) < count and v < len(views[o["id"]]["offsets"]) - 1:
                out.append((o["id"], v, view_points(views[o["id"]], v)))
    if not out:
        raise ValueError(f"{ds.root}: no test views to time")
    return out


def timing_stage(
    config: Config, data_root: Path = Path("data"), reports_root: Path = Path("reports")
) -> dict:
    """The time-complexity study: every trained model of the profile (its first seed) and the
    ablation's L2G variants (keys l2g.<variant>) on the same test clouds, one after the other
    in this process, each after `timing.warmup` untimed runs; raw cloud to filtered grasps
    (`l2g.evaluate.Predictor`), GPNet scoring every proposal its algorithm forms.
    reports/timing.json; one MLflow run per model in the experiment `timing`."""
    from l2g.config import MODELS
    from l2g.dataset import view_rng
    from l2g.evaluate import Predictor
    from l2g.tracking import Tracker
    from l2g.checkpoints import model_from_checkpoint
    from l2g.device import flush_denormal_arithmetic, resolve_device

    ecfg, tcfg = config.evaluate, config.timing
    seed = config.train.seeds[0]
    device = resolve_device(config.train.device)
    flush_denormal_arithmetic()
    clouds = timing_clouds(Path(data_root), tcfg.clouds)
    tracker = Tracker(root=project_root(reports_root))
    results: dict[str, dict] = {}
    timed = [(model, model, run_name(model, seed), "full")
             for model in [*config.train.models, *config.train.deco_models]]  # fmt: skip
    timed += [(f"l2g.{v}", "l2g", f"l2g.{v}-{seed}", v) for v in config.studies.ablation]
    for key, model, name, variant in timed:
        net, model_cfg, payload = model_from_checkpoint(
            Path(data_root) / "runs" / name / "checkpoint.pt", model, device
        )
        predictor = Predictor(
            net, model_cfg, ecfg.score_min, ecfg.max_width, device, proposal_cap=0
        )
        first_id, first_view, first_cloud = clouds[0]
        for _ in range(tcfg.warmup):
            predictor(first_cloud, view_rng(ecfg.seed, first_id, first_view))
        preds = [predictor(raw, view_rng(ecfg.seed, oid, v)) for oid, v, raw in clouds]
        ms = np.array([1000.0 * p.seconds for p in preds])
        result = {
            "model": model,
            "variant": variant,
            "steps": int(payload["step"]),
            "encoder": MODELS[model][1],
            "seed": seed,
            "points": model_cfg.points,
            "min_ms": float(ms.min()),
            "median_ms": float(np.median(ms)),
            "max_ms": float(ms.max()),
            "mean_ms": float(ms.mean()),
            "ms": [round(float(t), 3) for t in ms],  # per cloud, in the order of "views"
            "grasps_per_cloud": float(np.mean([len(p.scores) for p in preds])),
        }
        if MODELS[model][0] == "gpnet":
            n = np.array([p.proposals for p in preds])
            result["proposals"] = {
                "mean": float(n.mean()),
                "min": int(n.min()),
                "max": int(n.max()),
            }
            result["capped"] = int(sum(p.capped for p in preds))  # 0: every proposal scored
        results[key] = result
        run_id = tracker.start(
            "timing",
            f"timing-{name}",
            {
                "stage": "timing",
                "dvc_stage": "timing",
                "study": "timing",
                "model": model,
                "encoder": MODELS[model][1],
                "variant": variant,
                "seed": seed,
                "fraction": 1.0,
                "steps": int(payload["step"]),
                "params_hash": payload["run_hash"],
                "profile": config.profile,
            },
            {"timing": asdict(tcfg)},
        )
        tracker.log_metrics(
            run_id,
            {k: v for k, v in result.items() if k.endswith("_ms") or k == "grasps_per_cloud"},
        )
        tracker.finish(run_id)
    report = {
        "test_set": "synthetic-test",
        "clouds": len(clouds),
        "views": [f"{oid}/view_{v}" for oid, v, _ in clouds],
        "warmup": tcfg.warmup,
        "device": str(device),
        "torch_threads": torch_threads(),
        "models": results,
        "profile": config.profile,
        "commit": git_commit(Path.cwd()),
    }
    write_json(Path(reports_root) / "timing.json", report)
    return report


def torch_threads() -> int:
    import torch

    return int(torch.get_num_threads())


def report_stage(
    config: Config, reports_root: Path = Path("reports"), data_root: Path = Path("data")
) -> list[dict]:
    """reports/tables.md and tables.csv from reports/metrics, reports/train,
    reports/pretrain and reports/timing.json; reports/claims.md; reports/figures/ (with the
    qualitative scene's recording, from the predictions under data/eval)."""
    from l2g.report import headline, read_metrics, write_claims, write_figures, write_tables

    reports_root = Path(reports_root)
    commit = git_commit(project_root(reports_root))
    timing_file = reports_root / "timing.json"
    rows = write_tables(
        reports_root / "metrics",
        reports_root / "train",
        reports_root,
        config.profile,
        commit,
        reports_root / "pretrain" / "deco.json",
        timing_file,
    )
    metrics = read_metrics(reports_root / "metrics", config.profile)
    write_json(reports_root / "headline.json", headline(metrics))
    timing = json.loads(timing_file.read_text()) if timing_file.is_file() else None
    write_claims(metrics, timing, reports_root, config.profile, commit)
    write_figures(metrics, Path(data_root), reports_root, config.evaluate.ks)
    return rows


def model_stage_main(stage: str, argv: list[str]) -> None:
    """Entry point of the DVC model stages: `python stages/<stage>.py MODEL SEED` (train,
    evaluate) or `python stages/report.py`, in the repo root, reading ./params.yaml."""
    from l2g.config import load_config
    from l2g.workers import default_workers

    config = load_config("params.yaml")
    data, reports = config.paths.data_root, config.paths.reports_root
    if stage == "report":
        report_stage(config, reports, data)
        return
    if stage == "pretrain_deco":
        pretrain_stage(config, data, reports)
        return
    if stage == "timing":
        timing_stage(config, data, reports)
        return
    if stage == "study":
        if len(argv) != 2 or not argv[1].isdigit():
            raise SystemExit("usage: python stages/study.py KEY SEED (e.g. l2g.fps 0)")
        study_stage(config, argv[0], int(argv[1]), data, reports, workers=default_workers())
        return
    if len(argv) != 2 or not argv[1].isdigit():
        raise SystemExit(f"usage: python stages/{stage}.py MODEL SEED")
    model, seed = argv[0], int(argv[1])
    if stage == "train":
        train_stage(config, model, seed, data, reports)
    elif stage == "evaluate":
        evaluate_stage(config, model, seed, data, reports, workers=default_workers())
    else:
        raise SystemExit(f"unknown model stage {stage!r}")
