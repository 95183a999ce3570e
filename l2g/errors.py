"""The error of a bad profile or params key, shared by l2g.config and the sections it holds
(l2g/sets.py) without an import circle."""


class ConfigError(ValueError):
    """A params file has an unknown, missing or mistyped key, or a value out of range."""
