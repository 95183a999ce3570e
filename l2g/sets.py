"""Where the chain's two sets come from: made here by the data stages (objects, render,
annotate) or imported from folders in the authors' released layout by the import stage
(l2g/data/released.py). The `data` key of a profile.

The chain knows its sets by role, and a role is a folder of the profile's data (data/<role>):
  synthetic  the set the models train, are validated and are tested on (Table I): the
             procedural ShapeNetSem-8-like set here, GPNet's released ShapeNetSem-8 in the
             `released` profile;
  external   the unseen test set, every object of it a test object (Table II): meshes of
             pybullet_data in resting poses here, L2G's released YCB-76 there.
Each role is made by exactly one of the two: `data.generate` lists the roles the data stages
make (dvc.yaml's foreach), `data.released` the folders the import stage reads, by role.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from l2g.errors import ConfigError

ROLES = ("synthetic", "external")


@dataclass(frozen=True)
class ReleasedSetConfig:
    """One released folder (`l2g-exp data import-released`): `path` relative to the
    repository root or absolute; depth maps resized to `resolution` (the authors' loader:
    224; 0 keeps each map's size); `val_share` of the training list held out for validation
    (the release has none); `test_only`: every listed shape is a test object (YCB-76, which
    the paper only tests on); `crop`: the model input cropped to L2G's workspace, False for
    a set the authors feed whole (YCB-76: YCB76_Data does not crop). Keys left out keep
    these defaults."""

    SPARSE: ClassVar[bool] = True
    path: str = ""
    resolution: int = 224
    val_share: float = 0.1
    test_only: bool = False
    crop: bool = True

    def check(self, key: str) -> None:
        if not self.path:
            raise ConfigError(f"{key}.path: the folder of the released set, none given")
        if self.resolution < 0:
            raise ConfigError(f"{key}.resolution must be >= 0, got {self.resolution}")
        if not 0.0 <= self.val_share <= 0.5:
            raise ConfigError(f"{key}.val_share must be in [0, 0.5], got {self.val_share}")


@dataclass(frozen=True)
class DataConfig:
    generate: tuple[str, ...] = ROLES
    released: dict[str, ReleasedSetConfig] = field(default_factory=dict)

    def __post_init__(self) -> None:
        made, imported = list(self.generate), list(self.released)
        for role in made + imported:
            if role not in ROLES:
                raise ConfigError(f"data: unknown set {role!r}; the chain's sets are {ROLES}")
        if len(set(made)) != len(made) or set(made) & set(imported):
            raise ConfigError(
                f"data: each set is made once, by data.generate {made} or imported by "
                f"data.released {imported}"
            )
        missing = [r for r in ROLES if r not in made + imported]
        if missing:
            raise ConfigError(
                f"data: {missing} neither made (data.generate) nor imported (data.released)"
            )
        for role, cfg in self.released.items():
            cfg.check(f"data.released.{role}")
