"""The render and annotate stages, the data report and the data sets' statistics, and the
entry point of the DVC data stages (`stage_main`)."""

from __future__ import annotations

import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from l2g.config import (
    AnnotateConfig,
    Config,
    RenderConfig,
)
from l2g.data.dataset import DataSet, DatasetError, is_up_to_date, read_npz, view_points
from l2g.io import write_json, write_npz, write_text
from l2g.params import one_line_errors
from l2g.paths import project_root
from l2g.pipeline.common import (
    DATA_SETS,
    _key,
    _pct,
    _prune_folder,
    _read_report,
    read_timing,
    record_stage_modules,
    skipped_line,
    timing_folder,
    write_timing,
)
from l2g.tracking.tracker import git_commit
from l2g.workers.pool import object_rng, run_all


def _mean(values: list[float | None], digits: int) -> float | None:
    """The mean of the known values, rounded (None when none is known)."""
    known = [v for v in values if v is not None]
    return round(float(np.mean(known)), digits) if known else None


def _render_object(task: tuple[str, dict, RenderConfig, str]) -> dict:
    import trimesh

    from l2g.data.render import Intrinsics, render_views

    root, obj, cfg, key = task
    ds = DataSet(Path(root))
    path = ds.views(obj["id"])
    cached = is_up_to_date(path, key)
    if cached:
        views = read_npz(path, ("offsets",))
        return {
            "id": obj["id"],
            "cached": True,
            "ms_per_view": read_timing(ds, "render", obj["id"], "ms_per_view"),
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
    write_npz(path, **views, stage_hash=np.array(key))
    write_timing(ds, "render", obj["id"], ms_per_view=ms_per_view)
    return {
        "id": obj["id"],
        "cached": False,
        "ms_per_view": ms_per_view,
        "points": np.diff(views["offsets"]).tolist(),
    }


def _built_here(ds: DataSet, stage: str) -> dict:
    """The manifest of a set the data stages made or `data import` read from meshes; a set
    imported from the released layout is refused: its views and grasps are the authors' own
    files, which `stage` would overwrite."""
    manifest = ds.read_manifest()
    if manifest.get("kind") == "released":
        raise DatasetError(
            f"{ds.manifest_path}: {ds.name} was imported from the released layout, its views "
            f"and grasps are the authors' files; {stage} makes only sets built here "
            "(`l2g-exp data objects`, `l2g-exp data import`)"
        )
    return manifest


def render_set(cfg: RenderConfig, root: Path, workers: int, progress: bool = True) -> dict:
    """V partial views per object by ray casting; data/<set>/views/<id>.npz."""
    ds = DataSet(Path(root))
    manifest = _built_here(ds, "render")
    tasks = [
        (str(ds.root), o, cfg, _key("render", cfg, o["mesh_sha"])) for o in manifest["objects"]
    ]
    results = run_all(_render_object, tasks, workers, desc=f"render {ds.name}", progress=progress)
    _prune_folder(ds.root / "views", {o["id"] for o in manifest["objects"]}, ".npz")
    _prune_folder(timing_folder(ds, "render"), {o["id"] for o in manifest["objects"]}, ".json")
    fresh = [r for r in results if not r["cached"]]
    points = [p for r in results for p in r["points"]]
    return {
        "set": ds.name,
        "objects": len(results),
        "views": len(results) * cfg.views,
        "rendered_now": len(fresh),
        "ms_per_view": _mean([r["ms_per_view"] for r in results], 2),
        "points_per_view": {
            "min": int(min(points)),
            "median": float(np.median(points)),
            "max": int(max(points)),
        }
        if points
        else None,
    }


def _annotate_object(task: tuple[str, dict, AnnotateConfig, str]) -> dict:
    import trimesh

    from l2g.data.annotate import annotate_candidates
    from l2g.data.sim.trial import GraspSimulator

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
            stage_hash=np.array(key),
        )
        write_timing(ds, "annotate", obj["id"], sim_seconds=seconds)
    return _annotation_summary(ds, obj)


def _annotation_summary(ds: DataSet, obj: dict) -> dict:
    """Outcome histogram, and the positive contacts visible in each view (within 3.5 mm)."""
    from l2g.data.render import visible_contacts

    grasps = read_npz(ds.grasps(obj["id"]), ("outcome", "contacts", "success"))
    summary = {
        "id": obj["id"],
        "category": obj["category"],
        "outcomes": np.bincount(grasps["outcome"], minlength=7).tolist(),
        "sim_seconds": read_timing(ds, "annotate", obj["id"], "sim_seconds"),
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
    manifest = _built_here(ds, "annotate")
    tasks = [
        (str(ds.root), o, cfg, _key("annotate", cfg, o["mesh_sha"])) for o in manifest["objects"]
    ]
    results = run_all(
        _annotate_object, tasks, workers, desc=f"annotate {ds.name}", progress=progress
    )
    _prune_folder(ds.root / "grasps", {o["id"] for o in manifest["objects"]}, ".npz")
    _prune_folder(timing_folder(ds, "annotate"), {o["id"] for o in manifest["objects"]}, ".json")
    return annotation_report(ds.name, results)


def annotation_report(name: str, results: list[dict]) -> dict:
    from l2g.data.sim import OUTCOME_NAMES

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
    timed = [r for r in results if r["sim_seconds"] is not None]  # imported sets: no times
    sim_seconds = sum(r["sim_seconds"] for r in timed)
    trials = sum(sum(r["outcomes"]) for r in timed)
    total = block(results) if results else {}
    return {
        "set": name,
        **total,
        "trials_per_s": round(trials / sim_seconds, 1) if sim_seconds else None,
        "categories": {c: block(rows) for c, rows in sorted(by_cat.items())},
    }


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
        from l2g.pipeline.objects import build_external, build_synthetic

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


def run_import_stage(
    set_name: str,
    config: Config,
    data_root: Path = Path("data"),
    reports_root: Path = Path("reports"),
    repo_root: Path = Path("."),
) -> dict:
    """The import stage: the released folder of `data.released.<set>` read into data/<set>
    (l2g.data.released.import_released), its report in reports/data/objects-<set>.json, as the
    objects stage's. A folder that cannot be read at all is a one-line error."""
    from l2g.data.released import ReleasedError, import_released

    cfg = config.data.released.get(set_name)
    if cfg is None:
        raise ValueError(f"data.released has no set {set_name!r}: {sorted(config.data.released)}")
    source = Path(cfg.path) if Path(cfg.path).is_absolute() else Path(repo_root) / cfg.path
    start = time.perf_counter()
    try:
        report = import_released(
            source,
            Path(data_root) / set_name,
            cfg.resolution,
            cfg.val_share,
            cfg.test_only,
            cfg.crop,
        )
    except ReleasedError as err:
        raise SystemExit(f"data.released.{set_name}: {err}") from None
    report["stage_seconds"] = round(time.perf_counter() - start, 2)
    write_json(Path(reports_root) / "data" / f"objects-{set_name}.json", report)
    return report


@one_line_errors
def stage_main(stage: str, argv: list[str]) -> None:
    """Entry point of the DVC data stages: `python stages/<stage>.py SET` in the repo root,
    reading ./params.yaml (DVC tracks the keys each stage lists; a bad value: one line,
    l2g.params.one_line_errors); `import` is the import stage (run_import_stage)."""
    from l2g.params import stage_config
    from l2g.workers.pool import default_workers, use_backend

    record_stage_modules()
    if len(argv) != 1:
        raise SystemExit(f"usage: python stages/{stage}.py SET")
    config = stage_config("params.yaml")
    if stage == "import":
        run_import_stage(argv[0], config, config.paths.data_root, config.paths.reports_root)
        return
    use_backend(config.workers.backend)
    run_data_stage(
        stage,
        argv[0],
        config,
        config.paths.data_root,
        config.paths.reports_root,
        workers=default_workers(),
    )


def _conventions(objects: dict) -> str:
    """The import report's count of shapes per released-centre convention, in words."""
    n = {c: objects.get("centre_offset", {}).get(c, 0) for c in ("15mm", "none", "neither")}
    return f"{n['15mm']} with it, {n['none']} without, {n['neither']} neither"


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
        released = bool(objects) and "hausdorff_mm_max" not in objects  # the import's report
        for cat, c in s["categories"].items():
            shares = [_pct(c["outcomes"][k] / max(1, c["grasps"])) for k in names[1:]]
            shares = ["-"] * len(shares) if released else shares  # no failure causes released
            lines.append(
                f"| {cat} | {c['objects']} | {c['grasps']} | {_pct(c['positive_rate'])} | "
                + " | ".join(shares)
                + " |"
            )
        lines.append("")
        if released:
            check = objects.get("centre_check_mm")
            lines += [
                "Imported from the released layout (its labels say success or failure, not "
                "why)"
                + (
                    f"; released centres within {check:.3f} mm of the contacts' centres, "
                    "the simulator's 15 mm offset along Z taken off where a shape's have it "
                    f"({_conventions(objects)})."
                    if check is not None
                    else "."
                )
            ]
            for skip in objects.get("skipped", []):
                lines.append(f"- skipped {skipped_line(skip)}")
        elif objects:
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
                lines.append(f"- skipped {skipped_line(skip)}")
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
