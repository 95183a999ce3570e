"""params.yaml and a profile overlay read into a typed `l2g.config.Config`: the YAML read
with duplicate keys refused, the overlay merged key by key, every value coerced to its
field's type and checked (an unknown, missing or mistyped key is an error naming the key and
the file, never silently ignored), the profile's folders and the sizes checked against the
repository and the machine, and a Config written back as params. A DVC stage reads its
config with `stage_config` and runs under `one_line_errors`."""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import subprocess
import sys
import types
import typing
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal, ParamSpec, TypeVar, get_args, get_origin

import yaml

from l2g.config import Config, ConfigError, ModelConfig, PathsConfig
from l2g.errors import is_user_error
from l2g.io import write_bytes
from l2g.paths import OutsideError, in_experiment_copy

P = ParamSpec("P")
R = TypeVar("R")


def deep_merge(base: dict, overlay: dict, source: str, prefix: str = "") -> dict:
    """Overlay `overlay` on `base`; a key of the overlay absent from base is an error, but
    under an empty mapping of base (a mapping of names, e.g. data.released: {}) any key."""
    merged = dict(base)
    for key, value in overlay.items():
        name = f"{prefix}{key}"
        if key not in base:
            raise ConfigError(f"{source}: unknown key '{name}' (not in params.yaml)")
        if isinstance(value, dict) and isinstance(base[key], dict) and base[key]:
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
        if not math.isfinite(value):
            raise ConfigError(f"{source}: '{name}' must be a finite number, got {value!r}")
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
    if missing and not getattr(cls, "SPARSE", False):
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
        data = deep_merge(data, read_profile(params, profile), str(profile_path(params, profile)))
    return data


def read_profile(params: str | Path, profile: str | Path, seen: tuple[Path, ...] = ()) -> dict:
    """A profile's overlay. `extends: NAME` (a profile, or a .yaml path) takes that profile's
    overlay first and this file's keys over it, key by key: profiles/released.yaml is the
    paper's profile on the released data."""
    path = profile_path(params, profile)
    data = _read_yaml(path)
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str) or not base:
        raise ConfigError(f"{path}: 'extends' must name a profile, got {base!r}")
    if path.resolve() in seen:
        raise ConfigError(f"{path}: 'extends' goes round in a circle ({base})")
    return _overlay(read_profile(params, base, (*seen, path.resolve())), data)


def _overlay(base: dict, top: dict) -> dict:
    merged = dict(base)
    for key, value in top.items():
        both = isinstance(value, dict) and isinstance(base.get(key), dict)
        merged[key] = _overlay(base[key], value) if both else value
    return merged


def profile_path(params: str | Path, profile: str | Path) -> Path:
    """A profile's file: a path as given, or a name in profiles/ beside params.yaml."""
    path = Path(profile)
    return path if path.suffix else Path(params).parent / "profiles" / f"{profile}.yaml"


def check_studies(config: Config, source: str = "<config>") -> Config:
    """A profile's studies against its main runs: studies.steps within train.steps (the
    reference is the main run's checkpoint at that step), each M and nn of the sweeps once
    and within the cloud, and a main run of every model the studies compare with."""
    if config.studies.steps > config.train.steps:
        raise ConfigError(
            f"{source}: studies.steps ({config.studies.steps}) must be <= train.steps "
            f"({config.train.steps}): the reference is the main run's checkpoint at that step"
        )
    points = config.model.points
    for key in ("m", "nn"):
        values = getattr(config.studies, key)
        if len(set(values)) < len(values) or max(values, default=0) > points:
            raise ConfigError(
                f"{source}: studies.{key} {list(values)} must list each value once, each <= "
                f"model.points ({points}): a cloud has no more points to pick"
            )
    trained = {*config.train.models, *config.train.deco_models}
    missing = sorted({*config.studies.models, *config.studies.fraction_models} - trained)
    if missing:
        raise ConfigError(
            f"{source}: studies: {missing} have no main run (train.models / "
            "train.deco_models): the studies compare against them"
        )
    return config


def check_paths(
    config: Config,
    source: str = "<config>",
    params: str | Path = "params.yaml",
    overlay: Path | None = None,
) -> Config:
    """A profile's folders, resolved (normalised, links followed) from the repository of
    `params`: the default profile's are data/ and reports/ and the name `default` is
    params.yaml's alone (a profile `overlay` may not take it); every other profile's lie
    inside data/profiles/ and reports/profiles/ and neither equal, contain nor sit inside
    the folders of another profile in profiles/ (`overlay` itself, or, with none, a profile
    of the same name: params.yaml holding its keys in a DVC experiment, left out)."""
    root = Path(params).resolve().parent
    if overlay is not None and config.profile == "default":
        raise ConfigError(
            f"{source}: the profile name 'default' is params.yaml's; give the profile its "
            "own (profile: NAME)"
        )
    mine = _profile_folders(root, config.paths)
    for key, folder in mine.items():
        base = (root / key).resolve()
        if config.profile == "default":  # its folders hold data/profiles/, reports/profiles/
            if folder != base:
                raise ConfigError(
                    f"{source}: paths.{key} of the default profile must be {key}/ (dvc.yaml's "
                    f"committed outputs), got {getattr(config.paths, key)!r}"
                )
            continue
        given, profiles = getattr(config.paths, key), root / key / "profiles"
        written = Path(os.path.normpath(root / given))  # as given, no link followed
        if not written.is_relative_to(profiles) or written == profiles:
            inside = written.is_relative_to(root / key)
            where = "writes into the default profile's" if inside else "writes outside the"
            raise ConfigError(
                f"{source}: profile '{config.profile}' {where} {key}/ (paths.{key}: {given}); "
                f"give it a folder of its own under {key}/profiles/, e.g. "
                f"paths.{key}: {key}/profiles/{config.profile}"
            )
        if not (folder.is_relative_to(base / "profiles") and folder != base / "profiles"):
            raise ConfigError(
                f"{source}: paths.{key} ({given}) resolves to {folder}, outside "
                f"{base / 'profiles'}: a link below {key}/ leads elsewhere (a profile's "
                f"folders are {key}/profiles/NAME)"
            )
    for path, name, theirs in () if config.profile == "default" else _other_profiles(root):
        if (overlay is not None and path == overlay.resolve()) or (
            overlay is None and name == config.profile
        ):
            continue
        for key, folder in mine.items():
            other = theirs.get(key)
            if other is not None and (folder == other or other in folder.parents
                                      or folder in other.parents):  # fmt: skip
                raise ConfigError(
                    f"{source}: paths.{key} ({getattr(config.paths, key)}) overlaps the folder "
                    f"{other} of profile {name} ({path.name}); give the profile its own "
                    f"folder, e.g. paths.{key}: {key}/profiles/{config.profile}"
                )
    return config


def _profile_folders(root: Path, paths: PathsConfig) -> dict[str, Path]:
    return {key: (root / getattr(paths, key)).resolve() for key in ("data", "reports")}


def _other_profiles(root: Path) -> list[tuple[Path, str, dict[str, Path]]]:
    """(file, name, resolved folders) of each profile in profiles/ beside params.yaml that
    reads (one that does not is refused when it is loaded, not here)."""
    found = []
    for path in sorted((root / "profiles").glob("*.yaml")):
        try:
            overlay = read_profile(root / "params.yaml", path)
            paths = overlay.get("paths", {})
            name = overlay.get("profile", "default")
            folders = PathsConfig(**{k: v for k, v in paths.items() if k in ("data", "reports")})
        except (ConfigError, TypeError, AttributeError):
            continue
        found.append((path.resolve(), str(name), _profile_folders(root, folders)))
    return found


# The least memory a setting needs, from the config's own arithmetic: what the code must hold
# at once whatever else it allocates (float64 rays and depth per pixel; per candidate its two
# contacts, pitch and label; per cloud point its xyz and point features in float32; per
# classifier grasp its two contacts and pitch). Lower bounds: a setting above the machine's
# memory by these cannot run; one below may still not (the layers take more).
PIXEL_BYTES, CANDIDATE_BYTES, GRASP_BYTES = 32, 57, 28


def machine_memory() -> int | None:
    """This machine's physical memory in bytes (None where the system does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def _point_bytes(model: ModelConfig) -> int:
    """float32 xyz and the narrowest encoder's point features (128 x its width factor)."""
    width = 128 * min(model.encoder.width_factor, model.deco.width_factor)
    return 4 * (3 + max(1, round(width)))


def _refuse_over(source: str, sizes: Sequence[tuple[str, tuple[int, ...], int]]) -> None:
    """Each (keys, their values, bytes per unit): refused where the product exceeds memory."""
    memory = machine_memory()
    for keys, values, unit in sizes if memory is not None else ():
        need = math.prod(values) * unit
        if need > memory:
            given = " x ".join(f"{v:,}" for v in values)
            raise ConfigError(
                f"{source}: {keys} ({given}) needs at least {need / 2**30:.1f} GiB at once, "
                f"more than this machine's {memory / 2**30:.1f} GiB of memory"
            )


def check_model_size(model: ModelConfig, source: str = "<config>") -> ModelConfig:
    """One cloud of model.points through the network (an evaluation, a prediction): refused
    (ConfigError) where its points alone cannot fit this machine's memory."""
    _refuse_over(source, [("model.points", (model.points,), _point_bytes(model))])
    return model


def check_sizes(config: Config, source: str = "<config>") -> Config:
    """Every size that cannot fit this machine's memory refused before anything is allocated,
    from the config's own arithmetic (PIXEL_BYTES ...): width x height of a view, candidates
    of an object, points x batch of a training step (and of DeCo's pretraining), contacts x
    neighbours x batch of L2G's heads, classifier grasps x batch."""
    r, m, t, p = config.render, config.model, config.train, config.pretrain
    point = _point_bytes(m)
    check_model_size(m, source)
    _refuse_over(
        source,
        [
            ("render.width x render.height", (r.width, r.height), PIXEL_BYTES),
            ("annotate.candidates", (config.annotate.candidates,), CANDIDATE_BYTES),
            ("model.points x train.batch_size", (m.points, t.batch_size), point),
            (
                "model.l2g.m x model.l2g.nn x train.batch_size",
                (m.l2g.m, m.l2g.nn, t.batch_size),
                point,
            ),
            (
                "train.classifier_grasps x train.batch_size",
                (t.classifier_grasps, t.batch_size),
                GRASP_BYTES,
            ),
            ("pretrain.points x pretrain.batch_size", (p.points, p.batch_size), point),
        ]
        + [  # the budget study's settings train at their own points and batch
            (
                f"budget.settings.{name} points x batch_size",
                (s.points or m.points, s.batch_size or t.batch_size),
                point,
            )
            for name, s in config.budget.settings.items()
        ],
    )
    return config


def stage_config(params: str | Path = "params.yaml") -> Config:
    """A DVC stage's config (`load_config` of params.yaml). A bad value (`dvc exp run -S
    train.lr=nan`) is a ConfigError saying so; in a DVC experiment run in the workspace,
    params.yaml, which DVC rewrote with the -S values before the first stage, is first put
    back as at the experiment's baseline commit and the rewritten one kept in
    .dvc/tmp/failed-params.yaml (nothing lost); the error says where."""
    try:
        return load_config(params)
    except ConfigError as err:
        raise ConfigError(f"{err}{_experiment_params_put_back(Path(params))}") from None


def _experiment_params_put_back(params: Path) -> str:
    rev = os.environ.get("DVC_EXP_BASELINE_REV")
    if not rev or in_experiment_copy(params.parent) or not params.is_file():
        return ""
    try:
        baseline = subprocess.run(
            ["git", "show", f"{rev}:./{params.name}"],
            cwd=params.parent, capture_output=True, check=True,
        ).stdout  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return ""
    current = params.read_bytes()
    if current == baseline:
        return ""
    kept = params.parent / ".dvc" / "tmp" / "failed-params.yaml"
    write_bytes(kept, current)
    write_bytes(params, baseline)
    return (
        f"; {params.name} put back as at {rev[:7]} (the experiment's, with DVC's -S values, "
        f"kept in .dvc/tmp/{kept.name})"
    )


def one_line_errors(main: Callable[P, R]) -> Callable[P, R]:
    """A stage's entry point whose ConfigError (a bad params value, a diverged training),
    refused write (l2g.paths.OutsideError) or other error a user can act on (a malformed data
    file: l2g.errors.USER_ERRORS) ends the process with `error: ...` as one line on stderr and
    exit code 2, not a traceback in DVC's log."""

    @functools.wraps(main)
    def run(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return main(*args, **kwargs)
        except (ConfigError, OutsideError) as err:
            text = str(err) if isinstance(err, ConfigError) else f"{err.filename}: {err.strerror}"
            print("error: " + " ".join(text.split()), file=sys.stderr)
            raise SystemExit(2) from None
        except Exception as err:
            if not is_user_error(err):
                raise
            print("error: " + " ".join(str(err).split()), file=sys.stderr)
            raise SystemExit(2) from None

    return run


def load_config(params: str | Path = "params.yaml", profile: str | Path | None = None) -> Config:
    source = str(params) if profile is None else f"{params} + {profile}"
    config = config_from_dict(load_params(params, profile), source)
    overlay = None if profile is None else profile_path(params, profile)
    config = check_sizes(check_studies(config, source), source)
    return check_paths(config, source, params, overlay)


class _UniqueKeyLoader(yaml.SafeLoader):
    """yaml.safe_load that refuses a key given twice in one mapping (PyYAML keeps the last,
    so a duplicated key would silently override the first)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r}", key_node.start_mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep)


def _read_yaml(path: Path) -> dict:
    if not path.exists():
        raise ConfigError(f"{path}: file not found")
    if path.is_dir():
        raise ConfigError(f"{path}: a directory, not a params file")
    try:
        data = yaml.load(path.read_text(), Loader=_UniqueKeyLoader)  # noqa: S506 (safe loader)
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file") from None
    except yaml.YAMLError as err:
        where = getattr(err, "problem_mark", None)
        at = f" at line {where.line + 1}, column {where.column + 1}" if where else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ConfigError(f"{path}: not valid YAML{at}: {problem}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    return data


def as_params(value: Any) -> Any:
    """A config (or any part of it) as the params dict that builds it: dataclasses.asdict,
    except that a sparse class (a budget setting) lists only the keys it sets."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        sparse = getattr(value, "SPARSE", False)
        return {
            f.name: as_params(getattr(value, f.name))
            for f in dataclasses.fields(value)
            if not (sparse and getattr(value, f.name) is None)
        }
    if isinstance(value, dict):
        return {k: as_params(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [as_params(v) for v in value]
    return value


def default_params() -> dict:
    """The dataclass defaults as a params dict (used to check params.yaml mirrors them)."""
    return json.loads(json.dumps(as_params(Config())))
