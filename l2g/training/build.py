"""The networks from a profile's model section: the encoder and head configs of each model family
(`l2g_config`, `gpnet_config`; DeCo's is `l2g.training.pretrain.deco_config`), `build_model`, and
the pretrained DeCo encoder's weights loaded into a +DeCo model."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any

from l2g.config import MODELS, ModelConfig
from l2g.models.gpnet import GPNet
from l2g.models.gpnet_proposals import GPNetConfig
from l2g.models.l2g_net import L2GConfig, L2GNet
from l2g.models.pointnet2 import PointNet2Config

if TYPE_CHECKING:
    from l2g.models.deco import DeCoConfig


def encoder_config(model: ModelConfig, encoder: str = "pointnet2") -> PointNet2Config | DeCoConfig:
    """The encoder of a profile's model section: PointNet++ ("pointnet2") or DeCo ("deco")."""
    if encoder == "deco":
        from l2g.training.pretrain import deco_config  # DeCo's code only for a DeCo model

        return deco_config(model)
    return PointNet2Config().scaled(model.encoder.npoint_factor, model.encoder.width_factor)


def l2g_config(model: ModelConfig, encoder: str = "pointnet2") -> L2GConfig:
    """The network of a profile's model section, with PointNet++ or DeCo as its encoder."""
    return L2GConfig(encoder=encoder_config(model, encoder), **dataclasses.asdict(model.l2g))


def gpnet_config(model: ModelConfig, encoder: str = "pointnet2") -> GPNetConfig:
    """GPNet of a profile's model section, with PointNet++ or DeCo as its encoder."""
    return GPNetConfig(encoder=encoder_config(model, encoder), **dataclasses.asdict(model.gpnet))


def build_model(name: str, model: ModelConfig) -> L2GNet | GPNet:
    """The untrained network of model `name` (l2g.config.MODELS)."""
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}; known: {', '.join(MODELS)}")
    network, encoder, _ = MODELS[name]
    if network == "gpnet":
        return GPNet(gpnet_config(model, encoder))
    return L2GNet(l2g_config(model, encoder))


def frozen_encoder(name: str, model: ModelConfig) -> bool:
    """Whether the model trains its heads on a fixed encoder (DeCo without finetune)."""
    return uses_deco(name) and not model.deco.finetune


def load_pretrained_encoder(net: L2GNet, path: Path, model: ModelConfig) -> dict[str, Any]:
    """Load the pretrain_deco stage's encoder weights into net.encoder; their metadata."""
    from l2g.training.pretrain import deco_config, load_pretrained

    payload = load_pretrained(path, deco_config(model))
    net.encoder.load_state_dict(payload["state_dict"])
    return payload


def uses_deco(name: str) -> bool:
    return MODELS[name][1] == "deco"
