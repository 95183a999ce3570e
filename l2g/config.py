"""Typed configuration built from params.yaml and an optional profile overlay.

params.yaml is the default profile, grouped by stage; a profile (profiles/<name>.yaml)
overrides some of its keys. Both are checked against the dataclasses below: an unknown
key, a missing key or a value of the wrong type is an error that names the key and the
file, never silently ignored.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

import yaml

CATEGORIES = (
    "bowl",
    "bottle",
    "mug",
    "cylinder",
    "cuboid",
    "tissue_box",
    "soda_can",
    "toy_car",
)  # the ShapeNetSem-8 categories; l2g.objects.procedural generates each


class ConfigError(ValueError):
    """A params file has an unknown, missing or mistyped key."""


@dataclass(frozen=True)
class SyntheticObjectsConfig:
    """The procedural ShapeNetSem-8-like set: objects per category and split."""

    categories: tuple[str, ...] = CATEGORIES
    train: int = 8
    val: int = 2
    test: int = 4
    seed: int = 0
    density: float = 2.0  # kg/m^3, the GPNet simulator's volume * 2000 * 0.001

    def __post_init__(self) -> None:
        unknown = sorted(set(self.categories) - set(CATEGORIES))
        if unknown:
            raise ConfigError(
                f"objects.synthetic.categories: unknown {unknown}; known {CATEGORIES}"
            )
        for split in ("train", "val", "test"):
            if getattr(self, split) < 0:
                raise ConfigError(f"objects.synthetic.{split} must be >= 0")


@dataclass(frozen=True)
class ExternalObjectsConfig:
    """Meshes nobody here wrote (pybullet_data), dropped into stable resting poses."""

    count: int = 40  # source meshes; each gives up to max_poses objects
    max_poses: int = 2
    drops: int = 12  # random drops per mesh to find its resting poses
    drop_density: float = 500.0  # kg/m^3, realistic, for finding resting poses only
    density: float = 2.0  # kg/m^3, the simulator's labelling density (as the synthetic set)
    seed: int = 0


@dataclass(frozen=True)
class ObjectsConfig:
    synthetic: SyntheticObjectsConfig = field(default_factory=SyntheticObjectsConfig)
    external: ExternalObjectsConfig = field(default_factory=ExternalObjectsConfig)


@dataclass(frozen=True)
class RenderConfig:
    """Virtual depth cameras on the upper hemisphere looking at the object."""

    views: int = 5
    width: int = 640
    height: int = 480
    fov_y_deg: float = 45.0
    elevation_deg: tuple[float, float] = (20.0, 70.0)
    distance: tuple[float, float] = (0.45, 0.6)  # m, camera to the object's centre
    noise_std: float = 0.0  # m, Gaussian depth noise along each ray
    seed: int = 0

    def __post_init__(self) -> None:
        lo, hi = self.elevation_deg
        if not 0.0 < lo <= hi <= 90.0:
            raise ConfigError(f"render.elevation_deg must satisfy 0 < lo <= hi <= 90, got {lo, hi}")
        if self.views < 1:
            raise ConfigError("render.views must be >= 1")


@dataclass(frozen=True)
class AnnotateConfig:
    """Antipodal candidates on the mesh, each labelled by the simulator."""

    candidates: int = 1000  # per object: contact pairs x pitch angles
    angles: int = 9  # pitch angles per pair, evenly spaced over [0, pi]
    mu: float = 0.5  # friction coefficient of the antipodal test
    max_width: float = 0.085  # m
    enclosing_share: float = 0.5  # pairs across the whole object (vs first opposite wall)
    sim_mode: Literal["fast", "faithful"] = "fast"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.candidates < self.angles or self.angles < 1:
            raise ConfigError("annotate.candidates must be >= annotate.angles >= 1")
        if not 0.0 <= self.enclosing_share <= 1.0:
            raise ConfigError("annotate.enclosing_share must be in [0, 1]")


@dataclass(frozen=True)
class Config:
    profile: str = "default"  # each profile sets its own name; reports say which made them
    objects: ObjectsConfig = field(default_factory=ObjectsConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    annotate: AnnotateConfig = field(default_factory=AnnotateConfig)


def stage_hash(*sections: Any) -> str:
    """A short, stable hash of config sections (dataclasses), to tag outputs with."""
    blob = json.dumps([dataclasses.asdict(s) for s in sections], sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def deep_merge(base: dict, overlay: dict, source: str, prefix: str = "") -> dict:
    """Overlay `overlay` on `base`; a key of the overlay absent from base is an error."""
    merged = dict(base)
    for key, value in overlay.items():
        name = f"{prefix}{key}"
        if key not in base:
            raise ConfigError(f"{source}: unknown key '{name}' (not in params.yaml)")
        if isinstance(value, dict) and isinstance(base[key], dict):
            merged[key] = deep_merge(base[key], value, source, prefix=f"{name}.")
        else:
            merged[key] = value
    return merged


def _coerce(value: Any, tp: Any, name: str, source: str) -> Any:
    origin = get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: '{name}' must be a mapping, got {value!r}")
        return _build(tp, value, source, f"{name}.")
    if origin is Literal:
        if value not in get_args(tp):
            raise ConfigError(f"{source}: '{name}' must be one of {get_args(tp)}, got {value!r}")
        return value
    if origin in (typing.Union, types.UnionType):
        for arg in get_args(tp):
            if arg is type(None) and value is None:
                return None
            try:
                return _coerce(value, arg, name, source)
            except ConfigError:
                continue
        raise ConfigError(f"{source}: '{name}' has the wrong type: {value!r} ({tp})")
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{source}: '{name}' must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{name}[{i}]", source) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{source}: '{name}' must have {len(args)} items, got {value!r}")
        pairs = enumerate(zip(value, args, strict=True))
        return tuple(_coerce(v, a, f"{name}[{i}]", source) for i, (v, a) in pairs)
    if origin is dict:
        kt, vt = get_args(tp)
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: '{name}' must be a mapping, got {value!r}")
        return {
            _coerce(k, kt, name, source): _coerce(v, vt, f"{name}.{k}", source)
            for k, v in value.items()
        }
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{source}: '{name}' must be a number, got {value!r}")
        return float(value)
    if tp in (int, str, bool):
        if type(value) is not tp:
            raise ConfigError(f"{source}: '{name}' must be {tp.__name__}, got {value!r}")
        return value
    raise ConfigError(f"{source}: '{name}' has an unsupported type {tp}")


def _build(cls: type, data: dict, source: str, prefix: str = "") -> Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in names:
            raise ConfigError(
                f"{source}: unknown key '{prefix}{key}'; expected one of {sorted(names)}"
            )
    missing = sorted(names - set(data))
    if missing:
        raise ConfigError(f"{source}: missing key(s) {[prefix + m for m in missing]}")
    kwargs = {key: _coerce(data[key], hints[key], f"{prefix}{key}", source) for key in data}
    try:
        return cls(**kwargs)
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}") from None


def config_from_dict(data: dict, source: str = "<dict>") -> Config:
    return _build(Config, data, source)


def load_params(params: str | Path = "params.yaml", profile: str | Path | None = None) -> dict:
    """params.yaml merged with a profile overlay (a name in profiles/ or a path)."""
    params = Path(params)
    data = _read_yaml(params)
    if profile is not None:
        path = Path(profile)
        if not path.suffix:
            path = params.parent / "profiles" / f"{profile}.yaml"
        data = deep_merge(data, _read_yaml(path), str(path))
    return data


def load_config(params: str | Path = "params.yaml", profile: str | Path | None = None) -> Config:
    source = str(params) if profile is None else f"{params} + {profile}"
    return config_from_dict(load_params(params, profile), source)


def _read_yaml(path: Path) -> dict:
    if not path.exists():
        raise ConfigError(f"{path}: file not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    return data


def default_params() -> dict:
    """The dataclass defaults as a params dict (used to check params.yaml mirrors them)."""
    return json.loads(json.dumps(dataclasses.asdict(Config())))
