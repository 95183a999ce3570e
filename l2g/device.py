"""Where the networks run and in which numeric mode: the device, float32 denormals flushed
to zero (training, evaluation, timing and pretraining alike), and the training pass in
bfloat16 autocast on CUDA."""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator
from typing import ParamSpec, TypeVar

import torch
from torch import Tensor

P = ParamSpec("P")
R = TypeVar("R")

DENORMAL = 1e-30  # |w| below this is flushed to zero (float32 denormals start at 1.2e-38)


@torch.no_grad()
def flush_denormals_(module: torch.nn.Module) -> None:
    """Set weights of magnitude below DENORMAL to zero, in place.

    Adam with L2 weight decay walks the weights that get no data gradient (units a ReLU has
    switched off) towards zero until they are float32 denormals; CPU matrix kernels run about
    170 times slower on denormal operands (measured on a 768 x 256 layer: 1050 ms against
    6 ms), and torch.set_flush_denormal does not reach them. Flushing after each step keeps
    training and inference at full speed; the values lost are below 1e-30.
    """
    for p in module.parameters():
        p.masked_fill_(p.abs() < DENORMAL, 0.0)


_flushing = 0  # how many denormals_flushed blocks this thread is in (they nest)


@contextlib.contextmanager
def denormals_flushed() -> Iterator[None]:
    """Flush float32 denormals to zero in this process's CPU arithmetic (activations and
    gradients) for the block, and turn it off again after the outermost one. GPNet's
    backward pass slowed from 0.25 s to 1.7 s a step once trained weights made denormal
    intermediates (measured at step 400 of the default profile: the same batch, fresh
    weights 0.2-0.4 s); values below 1.2e-38 become 0. Every training, evaluation and timing
    call runs in it, for every model alike. The mode is the CPU's, process-wide: left on, it
    crashes Embree's ray casting (trimesh, embreex) and scipy's cKDTree build segfaulted
    after an in-process training, hence the block."""
    global _flushing
    if _flushing == 0:
        torch.set_flush_denormal(True)
    _flushing += 1
    try:
        yield
    finally:
        _flushing -= 1
        if _flushing == 0:
            torch.set_flush_denormal(False)


@contextlib.contextmanager
def denormals_kept() -> Iterator[None]:
    """IEEE denormal arithmetic for the block, inside a denormals_flushed one (flushing back
    on after it; nothing to do outside one): scipy's cKDTree build segfaults with flushing
    on for some clouds, e.g. a YCB view whose table points lie at z = 0 exactly (the
    released YCB sets keep them: l2g.data.released)."""
    if _flushing == 0:
        yield
        return
    torch.set_flush_denormal(False)
    try:
        yield
    finally:
        torch.set_flush_denormal(True)


def flushing_denormals(fn: Callable[P, R]) -> Callable[P, R]:
    """`fn` run inside denormals_flushed."""

    @functools.wraps(fn)
    def run(*args: P.args, **kwargs: P.kwargs) -> R:
        with denormals_flushed():
            return fn(*args, **kwargs)

    return run


def resolve_device(spec: str) -> torch.device:
    """ "auto": CUDA when present, else the CPU; or an explicit torch device string."""
    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(spec)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"train.device is {spec!r} but no CUDA device is available")
    return device


def bf16_forward(forward: Callable[..., dict[str, Tensor]], device: torch.device):
    """A network's training pass in bfloat16 autocast on CUDA, its outputs back in float32
    so that the losses are computed in float32; on the CPU `forward` itself (autocast off,
    so the CPU runs keep their exact numbers). On a GPU bf16 halves the activations' memory
    and runs the matrix products on the tensor cores; the geometry, distances and losses
    outside the network's layers see float32 inputs."""
    if device.type != "cuda":
        return forward

    def run(*args: object, **kwargs: object) -> dict[str, Tensor]:
        with torch.autocast("cuda", dtype=torch.bfloat16):
            out = forward(*args, **kwargs)
        return {k: v.float() if v.is_floating_point() else v for k, v in out.items()}

    return run
