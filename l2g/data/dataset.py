"""The on-disk dataset format (DESIGN.md, "On-disk dataset").

    data/<set>/manifest.json      objects: id, category, split, source, scale, resting pose,
                                  and what was skipped with the reason
    data/<set>/meshes/<id>.obj    visual / ray-cast mesh, metres, resting on z = 0
    data/<set>/collision/<id>.obj convex parts, one `o` block each
    data/<set>/urdf/<id>.urdf     simulator model
    data/<set>/views/<id>.npz     points (sum P_v, 3) float32, offsets (V+1,), camera_poses
                                  (V, 4, 4) camera-to-world (OpenGL camera: looks along -Z),
                                  K (3, 3), image_size (2,) as (width, height)
    data/<set>/grasps/<id>.npz    contacts (G, 2, 3), cos (G,), centres (G, 3),
                                  quats_wxyz (G, 4), widths (G,), success (G,) bool,
                                  outcome (G,) int8 (codes of l2g.data.sim)

Every per-object file carries `stage_hash`, the hash of the config and inputs that made
it, so an interrupted stage resumes by skipping the files that are already up to date.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from l2g.io import write_json

MANIFEST_VERSION = 1


class DatasetError(ValueError):
    """A data set on disk is missing a file or has one that cannot be read."""


@dataclass(frozen=True)
class DataSet:
    """Paths of one data set, e.g. data/synthetic."""

    root: Path

    @property
    def name(self) -> str:
        return self.root.name

    @property
    def manifest_path(self) -> Path:
        return self.root / "manifest.json"

    def mesh(self, obj_id: str) -> Path:
        return self.root / "meshes" / f"{obj_id}.obj"

    def collision(self, obj_id: str) -> Path:
        return self.root / "collision" / f"{obj_id}.obj"

    def urdf(self, obj_id: str) -> Path:
        return self.root / "urdf" / f"{obj_id}.urdf"

    def views(self, obj_id: str) -> Path:
        return self.root / "views" / f"{obj_id}.npz"

    def grasps(self, obj_id: str) -> Path:
        return self.root / "grasps" / f"{obj_id}.npz"

    def read_manifest(self) -> dict[str, Any]:
        path = self.manifest_path
        if not path.exists():
            raise DatasetError(f"{path}: no manifest; run `l2g-exp data objects` first")
        try:
            manifest = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise DatasetError(f"{path}: not valid JSON ({err})") from None
        if manifest.get("version") != MANIFEST_VERSION or "objects" not in manifest:
            raise DatasetError(f"{path}: not a version-{MANIFEST_VERSION} manifest")
        return manifest

    def write_manifest(self, manifest: dict[str, Any]) -> None:
        write_json(self.manifest_path, {"version": MANIFEST_VERSION, **manifest})

    def objects(self, split: str | None = None) -> list[dict[str, Any]]:
        objs = self.read_manifest()["objects"]
        return [o for o in objs if split is None or o["split"] == split]


def read_npz(path: Path, keys: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Load an .npz fully into memory; a missing file or key is a DatasetError."""
    if not path.exists():
        raise DatasetError(f"{path}: file not found")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except Exception as err:  # numpy raises several types for a corrupt archive
        raise DatasetError(f"{path}: cannot be read ({err})") from None
    missing = [k for k in keys if k not in arrays]
    if missing:
        raise DatasetError(f"{path}: missing arrays {missing}")
    if path.parent.name in LAYOUTS:
        check_layout(path, arrays, path.parent.name)
    return arrays


# The arrays of a set's per-object files (README "The data on disk"), by folder: each array's
# shape, its letters the counts the arrays share (G grasps, V views, P points), and its kind
# (f: finite floats, b: booleans, i: integers).
LAYOUTS: dict[str, dict[str, tuple[tuple[str | int, ...], str]]] = {
    "grasps": {
        "contacts": (("G", 2, 3), "f"),
        "cos": (("G",), "f"),
        "centres": (("G", 3), "f"),
        "quats_wxyz": (("G", 4), "f"),
        "widths": (("G",), "f"),
        "success": (("G",), "b"),
        "outcome": (("G",), "i"),
    },
    "views": {
        "points": (("P", 3), "f"),
        "offsets": (("V+1",), "i"),
        "camera_poses": (("V", 4, 4), "f"),
        "K": ((3, 3), "f"),
        "image_size": ((2,), "i"),
    },
}


_KINDS = {"f": np.floating, "b": np.bool_, "i": np.integer}
_KIND_NAMES = {"f": "floats", "b": "booleans", "i": "integers"}


def _shape(shape: tuple[str | int, ...]) -> str:
    return "(" + ", ".join(map(str, shape)) + ")"


def check_layout(path: Path, arrays: dict[str, np.ndarray], folder: str) -> None:
    """A DatasetError naming the file unless its arrays have the layout of LAYOUTS[folder]:
    the shapes, one count per letter across arrays, the kinds, finite floats, and for a views
    file offsets rising from 0 to the number of points."""
    counts: dict[str, int] = {}
    for name, (shape, kind) in LAYOUTS[folder].items():
        if name not in arrays:
            continue
        a = arrays[name]
        if a.ndim != len(shape) or not np.issubdtype(a.dtype, _KINDS[kind]):
            raise DatasetError(
                f"{path}: {name} is {a.dtype} {list(a.shape)}, expected {_KIND_NAMES[kind]} "
                f"{_shape(shape)}"
            )
        for want, got in zip(shape, a.shape, strict=True):
            if isinstance(want, int):
                if got != want:
                    raise DatasetError(
                        f"{path}: {name} is {list(a.shape)}, expected {_shape(shape)}"
                    )
                continue
            letter, extra = (want[0], 1) if want.endswith("+1") else (want, 0)
            if counts.setdefault(letter, got - extra) != got - extra:
                raise DatasetError(
                    f"{path}: {name} has {got} rows where the file's other arrays give "
                    f"{counts[letter] + extra}"
                )
        if kind == "f" and not np.isfinite(a).all():
            raise DatasetError(f"{path}: {name} holds NaN or infinite values")
    offsets = arrays.get("offsets")
    if folder == "views" and offsets is not None and "points" in arrays:
        if offsets[0] != 0 or offsets[-1] != len(arrays["points"]) or (np.diff(offsets) < 0).any():
            raise DatasetError(f"{path}: offsets do not cut its {len(arrays['points'])} points")


def is_up_to_date(path: Path, stage_hash: str) -> bool:
    """True when `path` exists, is readable and was made with `stage_hash`."""
    if not path.exists():
        return False
    try:
        with np.load(path, allow_pickle=False) as data:
            return "stage_hash" in data.files and str(data["stage_hash"]) == stage_hash
    except Exception:
        return False


def view_points(views: dict[str, np.ndarray], v: int) -> np.ndarray:
    """The points of view v of a views file: (P_v, 3) float32."""
    offsets = views["offsets"]
    return views["points"][offsets[v] : offsets[v + 1]]


# ------------------------------------------------------------ clouds as the models see them

CROP = (0.11, 0.11, 0.22)  # m: L2G keeps |x|, |y| <= 0.11 and z <= 0.22 (REFERENCE.md)
TABLE_Z = 0.002  # m: points at or below this height are table


def clean_cloud(points: np.ndarray, shelf: bool = True, crop: bool = True) -> np.ndarray:
    """L2G's input cleaning of a cloud (P, 3) in the table frame (metres): drop table points
    (z <= 2 mm) and crop to |x|, |y| <= 0.11, z <= 0.22. Returns (Q, 3), Q <= P. shelf /
    crop False: that step left out, as the authors' YCB loaders do (`model_input`)."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    keep = (z > TABLE_Z) | (not shelf)
    if crop:
        keep &= (np.abs(x) <= CROP[0]) & (np.abs(y) <= CROP[1]) & (z <= CROP[2])
    return points[keep]


def model_input(obj: dict[str, Any]) -> dict[str, bool]:
    """The cleaning rule of a manifest object: its `model_input` (shelf, crop), where an
    import wrote one (l2g.data.released), else both steps."""
    rule = obj.get("model_input", {})
    return {"shelf": bool(rule.get("shelf", True)), "crop": bool(rule.get("crop", True))}


def resample(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """A fixed-size cloud (n, 3) from points: (P, 3): n distinct points drawn at random when
    P >= n, else every point once plus n - P drawn again (duplicates change no PointNet++
    max-pool). The order is random either way. P must be > 0."""
    if len(points) == 0:
        raise ValueError("resample: the cloud is empty")
    if len(points) >= n:
        idx = rng.choice(len(points), size=n, replace=False)
    else:
        idx = np.concatenate(
            [np.arange(len(points)), rng.choice(len(points), size=n - len(points))]
        )
        rng.shuffle(idx)
    return points[idx]


def view_rng(seed: int, obj_id: str, view: int) -> np.random.Generator:
    """The generator that resamples view `view` of object `obj_id`: the same cloud every time
    for a seed, independent of which other views are read and in what order."""
    from l2g.workers.pool import object_rng

    return object_rng(seed, f"{obj_id}/view{view}")


def model_cloud(
    points: np.ndarray, n: int, rng: np.random.Generator, shelf: bool = True, crop: bool = True
) -> np.ndarray:
    """A view's raw points (P, 3), metres, table frame -> the model's input (n, 3) float32,
    still in metres: cleaned (`clean_cloud`), then resampled. Raises ValueError when
    nothing is left."""
    cleaned = clean_cloud(np.asarray(points, dtype=np.float64), shelf, crop)
    if len(cleaned) == 0:
        raise ValueError("no point left after removing the table and cropping to the workspace")
    return resample(cleaned, n, rng).astype(np.float32)


def fraction_subset(objects: list[dict[str, Any]], fraction: float, data_seed: int) -> list[dict]:
    """The training objects of the sample-complexity study: in every category, the first
    ceil(fraction x its count) objects (at least one) of one fixed permutation of them drawn
    from (data_seed, category), so the subsets are stratified by category, nested (0.25
    within 0.5 within 1) and independent of the training seed. Object order is kept."""
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    by_category: dict[str, list[dict[str, Any]]] = {}
    for obj in objects:
        by_category.setdefault(obj["category"], []).append(obj)
    from l2g.workers.pool import object_rng

    keep: set[str] = set()
    for category, members in sorted(by_category.items()):
        order = object_rng(data_seed, f"fraction/{category}").permutation(len(members))
        count = max(1, math.ceil(fraction * len(members) - 1e-9))
        keep.update(members[i]["id"] for i in order[:count])
    return [obj for obj in objects if obj["id"] in keep]


def test_objects(data_root: Path, test_set: str, split: str = "test") -> tuple[DataSet, list[dict]]:
    """The objects a test set evaluates: the synthetic set's test split, every object of the
    external set (all in its test split); split="val" gives the validation objects, for
    looking into a model without touching the test objects."""
    ds = DataSet(Path(data_root) / test_set)
    return ds, ds.objects(split)
