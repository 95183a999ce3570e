"""Data-parallel training over processes: torch DDP under torchrun, one process per CPU share
or GPU (gloo on the CPU, nccl on CUDA), with results that do not depend on the number of
processes beyond float rounding.

How a run splits (l2g/training/train.py's loop): every rank walks the same batch schedule and draws
the same per-step randomness (generators seeded by (seed, step), never a per-process stream);
rank r keeps examples [r * b, (r + 1) * b) of each global batch of train.batch_size = world * b
(`local_part`). DDP averages the ranks' gradients, so a loss that is a mean over a fixed
number of items per example (the clouds, the sampled contacts, the classifier grasps) is
already the one-process mean. A loss that is a mean over a number of items that varies by
example (GPNet's real and positive proposals, its grasp samples), or that is normalised by a
batch-wide share (L2G's reweighted predicted-grasp labels), needs the counts of every rank:
`rank_part` and `global_mean` all-reduce them. The logged values are all-reduced
(`mean_over_ranks`), so every rank holds the same history, and only rank 0 writes the
checkpoint, MLflow, the recordings and the reports.

In one process (no torchrun, or a world of 1) every function here is the identity of the
code without it: the default runs' numbers are bit for bit those of a plain loop.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import timedelta

import torch
import torch.distributed as dist
from torch import Tensor

from l2g.device import bf16_forward

COLLECTIVE_TIMEOUT = timedelta(hours=2)  # torch's default, 30 min, is below a long check


@dataclass(frozen=True)
class Ranks:
    """This process's place in the run: rank r of `world` processes (0 of 1 alone)."""

    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        """Rank 0: the one process that writes the run's files and logs."""
        return self.rank == 0

    @property
    def parallel(self) -> bool:
        return self.world > 1


def current() -> Ranks:
    """The ranks of the process group this process joined (`process_group`), else 0 of 1."""
    if dist.is_available() and dist.is_initialized():
        return Ranks(dist.get_rank(), dist.get_world_size())
    return Ranks()


@contextmanager
def process_group(device: torch.device) -> Iterator[Ranks]:
    """Join torchrun's process group for the block when this process is one of several
    (torchrun's WORLD_SIZE > 1): nccl on CUDA, each rank on GPU LOCAL_RANK, gloo on the CPU.
    Alone, nothing is set up and the block runs as a plain process. The others wait in the
    next step's all-reduce while rank 0 validates and runs the checkpoints' callbacks (the
    plateau check simulates grasps for minutes), hence the timeout of COLLECTIVE_TIMEOUT."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1 or dist.is_initialized():
        yield current()
        return
    if device.type == "cuda":
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    backend = "nccl" if device.type == "cuda" else "gloo"
    dist.init_process_group(backend, timeout=COLLECTIVE_TIMEOUT)
    try:
        yield current()
    finally:
        dist.destroy_process_group()


def local_part(batch_size: int, ranks: Ranks) -> slice:
    """This rank's examples of a global batch of batch_size = world * b: [r * b, (r + 1) * b)."""
    if batch_size % ranks.world:
        raise ValueError(
            f"train.batch_size {batch_size} does not split over {ranks.world} processes: "
            f"set it to a multiple of {ranks.world} or change --nproc"
        )
    size = batch_size // ranks.world
    return slice(ranks.rank * size, (ranks.rank + 1) * size)


@contextmanager
def main_first(ranks: Ranks) -> Iterator[None]:
    """Run the block on rank 0 first, then on the others (what rank 0 writes to a shared
    cache, the others then read)."""
    if ranks.parallel and not ranks.main:
        dist.barrier()
    yield
    if ranks.parallel and ranks.main:
        dist.barrier()


def global_sum(value: Tensor) -> Tensor:
    """The sum over ranks of a (detached) tensor, the same on every rank (nccl reduces on the
    rank's GPU, gloo on the CPU)."""
    on = torch.device("cuda", torch.cuda.current_device()) if _nccl() else torch.device("cpu")
    total = value.detach().to(on, copy=True)
    dist.all_reduce(total)
    return total.to(value.device)


def _nccl() -> bool:
    return dist.get_backend() == dist.Backend.NCCL


def rank_part(mean: Tensor, count: Tensor | int, ranks: Ranks | None) -> Tensor:
    """A rank's mean over its `count` items as its part of the mean over every rank's items
    under DDP's average over ranks: mean * count * world / (the count summed over ranks).
    Unchanged in one process, and where no rank has an item (the caller's empty value)."""
    if ranks is None or not ranks.parallel:
        return mean
    count = torch.as_tensor(count, dtype=torch.float64, device=mean.device)
    total = global_sum(count)
    if total.item() == 0:
        return mean
    if count.item() == 0:  # the rank's empty value (0, or NaN for a statistic) weighs nothing
        return torch.where(torch.isfinite(mean), mean, 0.0) * 0.0
    return mean * (count * ranks.world / total).to(mean.dtype)


def global_mean(values: Tensor, ranks: Ranks | None) -> Tensor:
    """The mean of `values` over every rank's items (detached where parallel)."""
    if ranks is None or not ranks.parallel:
        return values.mean()
    both = torch.stack([values.detach().sum(), values.new_tensor(values.numel())]).double()
    total = global_sum(both)
    return (total[0] / total[1]).to(values.dtype)


def mean_over_ranks(values: dict[str, float], ranks: Ranks) -> dict[str, float]:
    """The logged values as one process would log them: the mean over ranks of each rank's
    values (its losses' and statistics' `rank_part`s), the same dict on every rank."""
    if not ranks.parallel:
        return values
    names = sorted(values)
    stacked = torch.tensor([values[k] for k in names], dtype=torch.float64)
    total = global_sum(stacked) / ranks.world
    return dict(zip(names, total.tolist(), strict=True))


def data_parallel(net: torch.nn.Module, ranks: Ranks) -> torch.nn.Module:
    """The module a training step calls: `net`'s training pass (`TrainingPass`), alone, or of
    several ranks in DDP, which averages the gradients over the ranks in the backward pass.
    Some weights get no gradient in some configurations (a frozen encoder's, the sampler of
    the fixed-contact variants), hence find_unused_parameters."""
    step = TrainingPass(net)
    if not ranks.parallel:
        return step
    device = next(net.parameters()).device
    device_ids = [device.index] if device.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(
        step, device_ids=device_ids, find_unused_parameters=True
    )


class TrainingPass(torch.nn.Module):
    """A network's forward_train as its forward (DDP synchronises the gradients of what runs
    through its own forward call, and the networks' forward is their inference), in bf16
    autocast on CUDA with float32 outputs (`l2g.device.bf16_forward`)."""

    def __init__(self, net: torch.nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, *args: object, **kwargs: object) -> dict[str, Tensor]:
        device = next(self.net.parameters()).device
        return bf16_forward(self.net.forward_train, device)(*args, **kwargs)


def launch(argv: list[str], nproc: int) -> int:
    """Run `l2g-exp ARGV` under torchrun with nproc processes on this machine (the plain
    equivalent: torchrun --standalone --nproc_per_node N -m l2g.cli ARGV); its exit status."""
    from torch.distributed.run import get_args_parser, run

    args = get_args_parser().parse_args(
        ["--standalone", f"--nproc_per_node={nproc}", "-m", "l2g.cli", *argv]
    )
    try:
        run(args)
    except Exception as err:  # torchrun's ChildFailedError names the failed rank
        print(f"torchrun: {err}", file=sys.stderr)
        return 1
    return 0
