"""DeCo's self-supervised pretext tasks (REFERENCE.md, "DeCo encoder (code)"), on full-object
clouds normalised to the unit sphere.

- Denoising, for the local branch: Gaussian noise (std 0.02 per coordinate) added to the
  points; a linear head on the local features predicts each point's displacement back; the
  loss is the mean squared distance to the clean points. Its reference is the noise's own
  error (3 * 0.02^2 per point): the branch learns when it falls below that.
- Corpus (`corpus_clouds`): full-object clouds sampled on procedural shapes, half from the
  8 categories' generators with their training parameter ranges (so never a test object:
  the test objects' held-out band is not drawn) and half from shapes outside them (tori,
  cones, capsules, ellipsoids, convex hulls of random points), each seeded by its index.
- Contrast, for the global branch: 4 augmented views of each shape (a local patch dropped, a
  rotation about the up axis, a scale in [0.8, 1.25], jitter 0.01), a projection head on
  the global code, and the supervised-contrastive (SimCLR-style, several positives) loss with
  the shape as label; `view_match_accuracy` is the share of views whose nearest other view
  is of the same shape (chance: 3 / (4 S - 1) for S shapes).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from l2g.models.deco import DeCoEncoder

NOISE_STD = 0.02
VIEWS = 4
PATCH_SHARE = 0.1  # share of the points dropped around a random point
SCALE_RANGE = (0.8, 1.25)
JITTER = 0.01
TEMPERATURE = 0.1


OTHER_KINDS = ("torus", "cone", "capsule", "ellipsoid", "hull")


def _other_shape(kind: str, rng: np.random.Generator):
    import trimesh

    size = rng.uniform(0.03, 0.1, size=3)  # m, as the objects of the 8 categories
    if kind == "torus":
        major = size[0]
        return trimesh.creation.torus(major, major * rng.uniform(0.15, 0.5))
    if kind == "cone":
        return trimesh.creation.cone(size[0], 2 * size[1])
    if kind == "capsule":
        return trimesh.creation.capsule(height=2 * size[0], radius=size[1] / 2)
    if kind == "ellipsoid":
        mesh = trimesh.creation.icosphere(subdivisions=3)
        mesh.apply_scale(size)
        return mesh
    return trimesh.convex.convex_hull(rng.uniform(-1, 1, size=(int(rng.integers(8, 24)), 3)) * size)


def corpus_clouds(n_shapes: int, points: int, seed: int) -> tuple[np.ndarray, list[str]]:
    """(clouds (n_shapes, points, 3) float32 in metres, kinds): the pretraining corpus of the
    module docstring; shape i depends only on (seed, i)."""
    import trimesh

    from l2g.objects.procedural import CATEGORIES, generate

    clouds, kinds = np.zeros((n_shapes, points, 3), np.float32), []
    for i in range(n_shapes):
        rng = np.random.default_rng(np.random.SeedSequence((seed, i)))
        if rng.random() < 0.5:
            kind = str(rng.choice(CATEGORIES))
            mesh = generate(kind, rng, split="train").mesh
        else:
            kind = str(rng.choice(OTHER_KINDS))
            mesh = _other_shape(kind, rng)
        pts, _ = trimesh.sample.sample_surface(mesh, points, seed=rng)
        clouds[i] = pts
        kinds.append(kind)
    return clouds, kinds


def unit_sphere(cloud: Tensor) -> Tensor:
    """(B, N, 3) -> centred on the mean, scaled so that the farthest point is at radius 1."""
    centred = cloud - cloud.mean(dim=1, keepdim=True)
    radius = torch.linalg.vector_norm(centred, dim=-1).amax(dim=1).clamp_min(1e-12)
    return centred / radius[:, None, None]


def augment(cloud: Tensor, generator: torch.Generator) -> Tensor:
    """One augmented view of each cloud (B, N, 3): the PATCH_SHARE nearest points of a random
    point replaced by copies of random remaining ones (the size stays N), a rotation about z,
    an isotropic scale in SCALE_RANGE and Gaussian jitter."""
    b, n, _ = cloud.shape
    dev, dt = cloud.device, cloud.dtype
    drop = max(1, int(PATCH_SHARE * n))
    centre = cloud[torch.arange(b, device=dev), torch.randint(0, n, (b,), generator=generator)]
    nearest = torch.linalg.vector_norm(cloud - centre[:, None], dim=-1).argsort(dim=1)
    kept = nearest[:, drop:]
    refill = kept.gather(1, torch.randint(0, n - drop, (b, drop), generator=generator))
    out = cloud.gather(1, torch.cat([kept, refill], dim=1)[..., None].expand(-1, -1, 3))
    angle = torch.rand(b, generator=generator) * 2 * math.pi
    cos, sin = torch.cos(angle).to(dt), torch.sin(angle).to(dt)
    zero, one = torch.zeros_like(cos), torch.ones_like(cos)
    rot = torch.stack(
        [
            torch.stack([cos, -sin, zero], -1),
            torch.stack([sin, cos, zero], -1),
            torch.stack([zero, zero, one], -1),
        ],
        dim=1,
    ).to(dev)  # (B, 3, 3)
    low, high = SCALE_RANGE
    scale = (low + (high - low) * torch.rand(b, generator=generator)).to(dev, dt)
    jitter = torch.randn(out.shape, generator=generator).to(dev, dt) * JITTER
    return scale[:, None, None] * out @ rot.transpose(1, 2) + jitter


class PretextHeads(nn.Module):
    """The denoising head on the local features and the projection head on the global code."""

    def __init__(self, encoder: DeCoEncoder, projection: int = 128) -> None:
        super().__init__()
        cfg = encoder.cfg
        self.denoise = nn.Linear(cfg.local_widths[-1], 3)
        self.project = nn.Sequential(
            nn.Linear(cfg.code_dim, cfg.w(256)), nn.ReLU(), nn.Linear(cfg.w(256), projection)
        )


def denoising_loss(
    encoder: DeCoEncoder, heads: PretextHeads, clean: Tensor, generator: torch.Generator
) -> tuple[Tensor, Tensor]:
    """(loss, the noise's own error): mean squared distance to the clean points (B, N, 3)
    after and before the predicted displacement."""
    noisy = clean + torch.randn(clean.shape, generator=generator).to(clean) * NOISE_STD
    denoised = noisy + heads.denoise(encoder.local_features(noisy))
    loss = (denoised - clean).square().sum(-1).mean()
    return loss, (noisy - clean).square().sum(-1).mean().detach()


def contrastive_logits(
    encoder: DeCoEncoder, heads: PretextHeads, clouds: Tensor, generator: torch.Generator
) -> tuple[Tensor, Tensor]:
    """(similarities (V S, V S) / TEMPERATURE with the diagonal masked, labels (V S,)) of VIEWS
    augmented views of each of the S clouds (S, N, 3)."""
    s = clouds.shape[0]
    views = torch.cat([augment(clouds, generator) for _ in range(VIEWS)])
    z = F.normalize(heads.project(encoder.global_code(views)), dim=-1)
    logits = z @ z.T / TEMPERATURE
    logits = logits.masked_fill(torch.eye(len(z), dtype=torch.bool, device=z.device), -1e9)
    return logits, torch.arange(s, device=clouds.device).repeat(VIEWS)


def supervised_contrastive_loss(logits: Tensor, labels: Tensor) -> Tensor:
    """Mean over anchors of -mean log-probability of their positives (same label, not self)."""
    positive = (labels[:, None] == labels[None]) & ~torch.eye(
        len(labels), dtype=torch.bool, device=labels.device
    )
    log_prob = logits - torch.logsumexp(logits, dim=1, keepdim=True)
    return -(log_prob * positive).sum(1).div(positive.sum(1).clamp_min(1)).mean()


def view_match_accuracy(logits: Tensor, labels: Tensor) -> float:
    """Share of views whose most similar other view shows the same shape."""
    return (labels[logits.argmax(dim=1)] == labels).float().mean().item()


def pretrain_step(
    encoder: DeCoEncoder,
    heads: PretextHeads,
    optimiser: torch.optim.Optimizer,
    clouds: Tensor,
    generator: torch.Generator,
) -> dict[str, float]:
    """One optimiser step on both pretext tasks for a batch of full-object clouds (S, N, 3)
    (normalised here to the unit sphere)."""
    clouds = unit_sphere(clouds)
    denoise, noise = denoising_loss(encoder, heads, clouds, generator)
    logits, labels = contrastive_logits(encoder, heads, clouds, generator)
    contrast = supervised_contrastive_loss(logits, labels)
    optimiser.zero_grad(set_to_none=True)
    (denoise + contrast).backward()
    optimiser.step()
    return {
        "denoise": denoise.item(),
        "noise": noise.item(),
        "contrast": contrast.item(),
        "view_match": view_match_accuracy(logits.detach(), labels),
    }
