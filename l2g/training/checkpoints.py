"""Training checkpoints: written atomically, loaded with torch.load(weights_only=True), and
a trained network rebuilt from one (`model_from_checkpoint`); a file that cannot be used is a
`CheckpointError` naming it (weights that are not all finite included: a diverged run's).
A training checks each step's loss and weights (`check_step`): a run that diverges stops with
a `DivergedError` naming the step and the loss, before a checkpoint of it is written."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from l2g.config import MODELS, Config, ConfigError, ModelConfig
from l2g.device import flush_denormals_
from l2g.io import save_torch
from l2g.models.gpnet import (
    GPNet,
)
from l2g.models.l2g_net import L2GNet
from l2g.params import check_model_size, config_from_dict, deep_merge
from l2g.training.build import build_model

CHECKPOINT_FORMAT = "l2g-exp-checkpoint"


CHECKPOINT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: unreadable, another model, an incompatible config."""


class DivergedError(ConfigError):
    """A training whose loss or weights are no longer finite (a learning rate too high): a
    settings error, printed as one line."""


def nonfinite(state: Mapping[str, Any]) -> list[str]:
    """The names of the floating-point tensors of a state dict holding a NaN or an inf."""
    return [
        name
        for name, value in state.items()
        if isinstance(value, torch.Tensor)
        and value.is_floating_point()
        and not bool(torch.isfinite(value).all())
    ]


def check_step(label: str, step: int, loss: float, net: torch.nn.Module, lr: float) -> None:
    """Stop a training (DivergedError) whose step `step` gave a loss or left weights that are
    not finite: one line naming the run, the step and the loss."""
    bad = nonfinite(net.state_dict()) if math.isfinite(loss) else []
    if math.isfinite(loss) and not bad:
        return
    weights = f", {len(bad)} weight tensors no longer finite ({bad[0]})" if bad else ""
    raise DivergedError(
        f"train {label}: diverged at step {step} (loss {loss:g}{weights}); stopped before it is "
        f"saved: lower train.lr ({lr:g})"
    )


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    """Write a checkpoint atomically (save_torch)."""
    save_torch(path, payload)


def load_checkpoint(path: str | Path, model: str | None = "l2g") -> dict[str, Any]:
    """A checkpoint's payload, with torch.load(weights_only=True). Refuses a file that is not
    an l2g-exp checkpoint, is of another version or, when `model` is given, another model."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise CheckpointError(
            f"{path}: not a torch checkpoint that loads safely (torch.load with weights_only=True "
            f"refused it: {type(err).__name__})"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not an l2g-exp checkpoint")
    if payload.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint version {payload.get('version')}, this code reads "
            f"version {CHECKPOINT_VERSION}; retrain with `dvc repro`"
        )
    if model is not None and payload.get("model") != model:
        raise CheckpointError(
            f"{path}: a checkpoint of model {payload.get('model')!r}, not {model!r}"
        )
    bad = nonfinite(payload.get("state_dict") or {})
    if bad:
        raise CheckpointError(
            f"{path}: its weights are not finite ({len(bad)} tensors hold NaN or inf, first "
            f"{bad[0]}): a diverged training's; train it again"
        )
    return payload


def model_from_checkpoint(
    path: str | Path, model: str | None = "l2g", device: torch.device | str = "cpu"
) -> tuple[L2GNet | GPNet, ModelConfig, dict[str, Any]]:
    """The trained network (eval mode, on device), its model config and the payload; model
    None takes whichever model the checkpoint holds."""
    payload = load_checkpoint(path, model)
    model = model or payload.get("model")
    if model not in MODELS:
        raise CheckpointError(f"{path}: a checkpoint of an unknown model {model!r}")
    try:
        # keys this code added since the checkpoint was written take their defaults
        # (model.l2g.variant: "full", the only network before the ablation)
        defaults = json.loads(json.dumps(dataclasses.asdict(Config())))
        merged = deep_merge(defaults, {"model": payload["model_config"]}, str(path))
        model_cfg = check_model_size(config_from_dict(merged, str(path)).model, str(path))
    except (KeyError, ValueError) as err:
        raise CheckpointError(f"{path}: incompatible model config ({err})") from None
    net = build_model(model, model_cfg)
    try:
        net.load_state_dict(payload["state_dict"])
    except RuntimeError as err:
        raise CheckpointError(
            f"{path}: the weights do not fit this code's {model} network ({err})"
        ) from None
    flush_denormals_(net)
    return net.to(device).eval(), model_cfg, payload
