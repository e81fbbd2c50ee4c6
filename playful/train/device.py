"""Where training runs: device choice, precision, memory format, host-to-device copies and DDP.

On CUDA the defaults are bf16 autocast (where the GPU supports it), channels_last
activations, pinned host batches copied with ``non_blocking=True``, and NCCL for DDP.
On the CPU they are fp32, the default memory format and gloo. ``torchrun`` sets
RANK / WORLD_SIZE / LOCAL_RANK; without them this is a single process.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import sys
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn

from playful.train.config import available_cores

log = logging.getLogger(__name__)

__all__ = ["Runtime", "pick_device", "setup_runtime"]


def pick_device(name: str) -> torch.device:
    """``auto`` -> CUDA when available, else CPU; ``cuda`` without a GPU is a ValueError."""
    if name == "cuda" or (name == "auto" and torch.cuda.is_available()):
        if not torch.cuda.is_available():
            raise ValueError("--device cuda: no CUDA GPU is visible to PyTorch (use --device cpu or auto)")
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
    return torch.device("cpu")


def pick_dtype(precision: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype, or None for plain fp32."""
    if precision == "fp32":
        return None
    if precision == "bf16":
        return torch.bfloat16
    # auto: bf16 on GPUs that run it natively (Ampere and later); fp32 on the CPU, where bf16 is slower on most cores
    return torch.bfloat16 if device.type == "cuda" and torch.cuda.is_bf16_supported() else None


@dataclass
class Runtime:
    device: torch.device
    dtype: torch.dtype | None
    rank: int = 0
    world: int = 1
    compile: bool = False
    workers: int = 0  # DataLoader workers per rank

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def memory_format(self) -> torch.memory_format:
        return torch.channels_last if self.device.type == "cuda" else torch.preserve_format

    def autocast(self):
        if self.dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device.type, dtype=self.dtype)

    def to_device(self, batch: dict) -> dict:
        """Tensors to the device (non-blocking from pinned memory on CUDA); images in channels_last there."""
        out = {}
        for k, v in batch.items():
            if isinstance(v, torch.Tensor):
                v = v.to(self.device, non_blocking=True)
                if v.dim() == 4 and self.device.type == "cuda":
                    v = v.contiguous(memory_format=torch.channels_last)
            out[k] = v
        return out

    def wrap(self, model: nn.Module) -> nn.Module:
        """DDP around the model when there are several ranks; torch.compile on top when asked."""
        wrapped = model
        if self.world > 1:
            ids = [self.device.index] if self.device.type == "cuda" else None
            wrapped = nn.parallel.DistributedDataParallel(model, device_ids=ids)
        return torch.compile(wrapped) if self.compile else wrapped

    def sync_buffers(self, model: nn.Module) -> None:
        """Rank 0's buffers (BatchNorm running statistics) on every rank; DDP only does this before a forward."""
        if self.world > 1:
            for buffer in model.buffers():
                dist.broadcast(buffer, 0)

    def sum_all(self, values: list[float]) -> list[float]:
        """Each value summed over the ranks (every rank must call it)."""
        if self.world == 1:
            return values
        totals = torch.tensor(values, dtype=torch.float64, device=self.device)
        dist.all_reduce(totals)
        return totals.tolist()

    def barrier(self) -> None:
        if self.world > 1:
            dist.barrier()

    def close(self) -> None:
        if self.world > 1 and dist.is_initialized():
            dist.destroy_process_group()


def cpu_threads(world: int, workers: int) -> int:
    """Compute threads per rank on the CPU: the cores left once every rank's decoding workers have theirs.

    OpenMP threads spin-wait for each other, so one that shares its core with a busy
    process stalls every op: on 2 cores beside one other busy process, a BYOL step
    (batch 32, 64 px) took 1.42 s with 2 threads and 0.14 s with 1. Set
    OMP_NUM_THREADS to choose yourself.
    """
    return max(1, available_cores() // max(1, world) - workers)


def keep_freed_memory() -> bool:
    """Ask glibc to serve large blocks from its heap and keep freed memory (Linux only; no-op elsewhere).

    Every step builds a fresh batch of tens of MB and drops the last. By default glibc
    maps each such block anew and unmaps it on free, so every step page-faults its
    batch in again: on 2 cores that costs the streamed BYOL step at 112 px ~10% (145
    pairs/s, against 160 with freed memory kept). The price is that the process keeps its
    peak heap until it exits, which a training run does anyway.
    """
    if sys.platform != "linux":
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        M_TRIM_THRESHOLD, M_MMAP_THRESHOLD, INT_MAX = -1, -3, 2**31 - 1  # mallopt takes C ints
        return bool(libc.mallopt(M_MMAP_THRESHOLD, 1 << 30)) and bool(libc.mallopt(M_TRIM_THRESHOLD, INT_MAX))
    except (OSError, AttributeError):  # not glibc (musl, ...): keep its defaults
        return False


def setup_runtime(config) -> Runtime:
    """Pick device and precision; join the process group when launched by torchrun."""
    device = pick_device(config.device)
    if device.type == "cuda":
        torch.cuda.set_device(device)
        torch.backends.cudnn.benchmark = True
        torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = True
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = 0
    if world > 1:
        if not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        rank, world = dist.get_rank(), dist.get_world_size()
    workers = config.worker_count(device.type)
    if device.type == "cpu" and "OMP_NUM_THREADS" not in os.environ:
        torch.set_num_threads(cpu_threads(world, workers))
    keep_freed_memory()
    rt = Runtime(device, pick_dtype(config.precision, device), rank, world, config.compile, workers)
    log.info("training on %s, %s, rank %d of %d, %d data workers, %d threads", device, rt.dtype or "fp32", rank,
             world, workers, torch.get_num_threads())
    return rt
