"""DeCo's pretext tasks: augmentations, the contrastive loss by hand, and pretraining steps
that lower both losses on a few hand-built shapes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from l2g.models.deco import DeCoConfig, DeCoEncoder
from l2g.training.pretrain import (
    OTHER_KINDS,
    PretextHeads,
    augment,
    corpus_clouds,
    pretrain_step,
    supervised_contrastive_loss,
    unit_sphere,
    view_match_accuracy,
)


def shapes(n: int = 96) -> torch.Tensor:
    """A flat box, a tall box and a sphere as (3, n, 3) surface points."""
    g = torch.Generator().manual_seed(0)
    sphere = torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=-1)
    cube = torch.rand(n, 3, generator=g) * 2 - 1
    face = torch.randint(0, 3, (n,), generator=g)
    cube[torch.arange(n), face] = torch.sign(cube[torch.arange(n), face])
    return torch.stack(
        [cube * torch.tensor([1.0, 1.0, 0.2]), cube * torch.tensor([0.3, 0.3, 1.0]), sphere]
    )


def test_unit_sphere_and_augment() -> None:
    clouds = unit_sphere(shapes() * 5 + 2)
    assert torch.linalg.vector_norm(clouds, dim=-1).amax(1).sub(1).abs().max() < 1e-6
    g = torch.Generator().manual_seed(1)
    view = augment(clouds, g)
    assert view.shape == clouds.shape
    # up-axis rotation and isotropic scale: heights scale, the xy radius spread too
    ratio = view[..., 2].abs().amax(1) / clouds[..., 2].abs().amax(1)
    assert ((ratio > 0.75) & (ratio < 1.35)).all()
    assert not torch.allclose(view, clouds)


def test_supervised_contrastive_loss_by_hand() -> None:
    labels = torch.tensor([0, 1, 0, 1])
    logits = torch.tensor(
        [[-1e9, 0.0, 2.0, 0.0], [0.0, -1e9, 0.0, 1.0], [2.0, 0.0, -1e9, 0.0], [0.0, 1.0, 0.0, -1e9]]
    )
    lp = lambda row, j: logits[row, j] - torch.logsumexp(logits[row], 0)  # noqa: E731
    expected = -(lp(0, 2) + lp(1, 3) + lp(2, 0) + lp(3, 1)) / 4
    torch.testing.assert_close(supervised_contrastive_loss(logits, labels), expected)
    assert view_match_accuracy(logits, labels) == 1.0


def test_pretraining_steps_lower_both_losses() -> None:
    torch.manual_seed(0)
    enc = DeCoEncoder(DeCoConfig(width_factor=0.25, k_local=4, k_global=8))
    heads = PretextHeads(enc)
    opt = torch.optim.Adam([*enc.parameters(), *heads.parameters()], lr=3e-3)
    clouds = shapes()
    g = torch.Generator().manual_seed(0)
    history = [pretrain_step(enc, heads, opt, clouds, g) for _ in range(40)]
    first = {k: sum(h[k] for h in history[:5]) / 5 for k in history[0]}
    last = {k: sum(h[k] for h in history[-5:]) / 5 for k in history[0]}
    assert last["denoise"] < first["denoise"]
    assert last["contrast"] < first["contrast"]
    assert first["noise"] == pytest.approx(3 * 0.02**2, rel=0.2)


def test_corpus_is_seeded_mixed_and_full_object() -> None:
    clouds, kinds = corpus_clouds(12, 256, seed=3)
    assert clouds.shape == (12, 256, 3) and clouds.dtype == "float32"
    again, kinds2 = corpus_clouds(12, 256, seed=3)
    np.testing.assert_array_equal(clouds, again)
    assert kinds == kinds2
    assert any(k in OTHER_KINDS for k in kinds) and any(k not in OTHER_KINDS for k in kinds)
    other, _ = corpus_clouds(12, 256, seed=4)
    assert not np.array_equal(clouds, other)
    extent = clouds.max(1) - clouds.min(1)
    assert (extent > 0.005).all() and (extent < 0.5).all()  # metres, object-sized


def test_pretrain_writes_weights_metrics_and_refuses_other_files(tmp_path) -> None:
    from l2g.config import PretrainConfig
    from l2g.training.pretrain import load_pretrained, pretrain

    cfg = PretrainConfig(shapes=6, val_shapes=4, points=64, steps=3, batch_size=2, device="cpu")
    deco = DeCoConfig(width_factor=0.25, k_local=4, k_global=6)
    out = pretrain(cfg, deco, tmp_path / "deco.pt", progress=False)
    again = pretrain(cfg, deco, tmp_path / "again.pt", progress=False)
    assert out.report["hash"] == again.report["hash"]  # deterministic
    for when in ("before", "after"):
        m = out.report[when]
        assert m["noise"] == pytest.approx(3 * cfg.noise**2, rel=0.3)
        assert m["chance"] == pytest.approx(3 / (4 * 2 - 1))
        assert 0.0 <= m["view_match"] <= 1.0
    assert [r["step"] for r in out.history] == [3]
    payload = load_pretrained(tmp_path / "deco.pt", deco)
    enc = DeCoEncoder(deco)
    enc.load_state_dict(payload["state_dict"])
    with pytest.raises(ValueError, match="rerun pretrain_deco"):
        load_pretrained(tmp_path / "deco.pt", DeCoConfig(width_factor=0.5))
    with pytest.raises(ValueError, match="no pretrained"):
        load_pretrained(tmp_path / "missing.pt")
    torch.save({"something": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not pretrained DeCo weights"):
        load_pretrained(tmp_path / "other.pt")
