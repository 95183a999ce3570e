"""The error of a bad profile or params key, shared by l2g.config and the sections it holds
(l2g/sets.py) without an import circle; and which of the library's errors a user can act on,
for the CLI and the DVC stages' entry points to answer with one line instead of a traceback."""

from __future__ import annotations

import sys


class ConfigError(ValueError):
    """A params file has an unknown, missing or mistyped key, or a value out of range."""


# the library's errors a user can act on, each naming its file or setting: (module, class)
USER_ERRORS = (
    ("l2g.config", "ConfigError"),
    ("l2g.data.dataset", "DatasetError"),
    ("l2g.data.released", "ReleasedError"),
    ("l2g.training.checkpoints", "CheckpointError"),
    ("l2g.data.cloud_io", "CloudError"),
    ("l2g.tracking.recording", "RecordingError"),
    ("l2g.data.objects.checks", "MeshError"),
    ("l2g.workers.ray_backend", "BackendError"),
)


def is_user_error(err: BaseException) -> bool:
    """Whether `err` is one of USER_ERRORS (a module not imported raised none of them, so
    checking costs no import, and this core module imports none of theirs)."""
    return any(
        isinstance(err, getattr(sys.modules[module], name))
        for module, name in USER_ERRORS
        if module in sys.modules
    )
