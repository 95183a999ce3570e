"""How the tables, figures and claims name the models and their sampling variants: the one
place report.py, figures.py and claims.py take them from."""

from __future__ import annotations

MODEL_NAMES = {
    "l2g": "L2G",
    "l2g_deco": "L2G+DeCo",
    "l2g_deco_scratch": "L2G+DeCo, untrained (control)",
    "gpnet": "GPNet",
    "gpnet_deco": "GPNet+DeCo",
}
ORDER = tuple(MODEL_NAMES)
VARIANT_NAMES = {"full": "full", "fps": "FPS", "no_sample": "no sample", "no_proj": "w/o proj"}


def model_name(model: str, variant: str = "full") -> str:
    """How the tables and figures name a model and its sampling variant: "L2G (FPS)"."""
    name = MODEL_NAMES.get(model, model)
    return name if variant == "full" else f"{name} ({VARIANT_NAMES.get(variant, variant)})"
