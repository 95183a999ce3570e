"""Where a profile's runs and data are, for the commands that read them (predict, validate,
bench): a model given by run name is looked up in the profile's data folder, and an error
names the profile to pass or to run, each path it tried once."""

from __future__ import annotations

import re
from pathlib import Path

from l2g.cli.common import PROFILES, fail

DEFAULT = "default"
RUN_NAME = re.compile(r"(?P<model>[a-z_0-9]+?)(\.[A-Za-z_0-9.]+)?-(?P<seed>[0-9]+)")


def profile_flag(profile: str | None) -> str:
    """` --profile NAME` for a command line, nothing for the default."""
    return "" if profile in (None, DEFAULT) else f" --profile {profile}"


def repro_line(profile: str | None) -> str:
    """The command that makes a profile's data and runs."""
    return f"`l2g-exp repro{profile_flag(profile)}`"


def profile_data_roots(params: Path) -> dict[str, Path]:
    """Each profile's data folder (its paths.data) beside `params`, the default's first;
    profiles that do not load are left out (their own commands say why)."""
    from l2g.config import ConfigError
    from l2g.params import load_config

    roots: dict[str, Path] = {}
    if not Path(params).is_file():
        return roots
    for name in (DEFAULT, *PROFILES):
        try:
            config = load_config(params, None if name == DEFAULT else name)
        except (ConfigError, OSError):
            continue
        roots[name] = config.paths.data_root
    return roots


def owner(path: Path, roots: dict[str, Path]) -> str | None:
    """The profile whose data folder holds `path` (the deepest match: data/profiles/smoke is
    inside data/), None when none does."""
    where = Path(path).resolve()
    found, depth = None, -1
    for name, root in roots.items():
        root = Path(root).resolve()
        if where.is_relative_to(root) and len(root.parts) > depth:
            found, depth = name, len(root.parts)
    return found


def unique(paths: list[Path]) -> list[Path]:
    """The paths in order, each once."""
    seen: dict[str, Path] = {}
    for path in paths:
        seen.setdefault(str(path), path)
    return list(seen.values())


def find_checkpoint(spec: str, data_root: Path, profile: str | None, params: Path) -> Path:
    """--model SPEC: a checkpoint file, a run folder, or a run name in the profile's
    data_root/runs/. A one-line error otherwise: the paths tried (each once), and either the
    profile whose runs hold it or how to make it."""
    path = Path(spec)
    in_runs = Path(data_root) / "runs" / spec / "checkpoint.pt"
    tried = unique([path, path / "checkpoint.pt", in_runs])
    for candidate in tried:
        if candidate.is_file():
            return candidate
    name = profile or DEFAULT
    elsewhere = [
        other
        for other, root in profile_data_roots(params).items()
        if other != name and (Path(root) / "runs" / spec / "checkpoint.pt").is_file()
    ]
    head = f"--model {spec}: no checkpoint found (tried {', '.join(map(str, tried))})"
    if elsewhere:
        fail(f"{head}; profile {elsewhere[0]} has run {spec}: add --profile {elsewhere[0]}")
    run = RUN_NAME.fullmatch(spec)
    if run and "/" not in spec:
        fail(
            f"{head}; make run {spec} of profile {name} with {repro_line(profile)} (or "
            f"`l2g-exp train {run['model']} --seed {run['seed']}{profile_flag(profile)}` once "
            "its data is made), or pass the path of a checkpoint.pt"
        )
    fail(f"{head}; pass a checkpoint.pt, a run folder or a run name such as l2g-0")


def missing_data(what: str, data_root: Path, profile: str | None, params: Path,
                 checkpoint: Path | None = None) -> str:  # fmt: skip
    """The error of a command whose profile has no data yet: `what` is missing under
    data_root; the profile whose data holds the checkpoint (add --profile), else the command
    that makes this profile's data."""
    name = profile or DEFAULT
    if checkpoint is not None:
        other = owner(checkpoint, profile_data_roots(params))
        if other is not None and other != name:
            return (
                f"{what}: profile {name} has no data there; {checkpoint} is a run of profile "
                f"{other}: add --profile {other}"
            )
    return f"{what}: profile {name} has no data there yet; make it with {repro_line(profile)}"
