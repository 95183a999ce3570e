"""The `l2g-exp` command line. Every command calls the same l2g.pipeline functions as the DVC
stages, so `l2g-exp data render synthetic` and `dvc repro render@synthetic` are the same code. The
top of the import graph: it may import every part of l2g/, and nothing of l2g imports it."""

from l2g.cli import bench, data, stages, tools  # noqa: F401  (each registers its commands)
from l2g.cli.common import app, fail, is_user_error

__all__ = ["app", "fail", "is_user_error"]
