"""How a training step runs on one kind of device: memory format, bf16 autocast, torch.compile,
intra-op threads and loader workers (the [speed] table of schemas/train.v1.json, one sub-table per
device kind).

None of these change what is learned beyond rounding: channels-last reorders the same sums, bf16
autocast rounds the forward's convolution operands to 8 mantissa bits (the loss, GroupNorm and the
optimiser stay float32). `datagen bench train` measures each against the float32 step.
"""

from __future__ import annotations

import os
from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import Any

import torch

from datagen.schemas import section_defaults


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity where the OS has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


@dataclass(frozen=True)
class StepSpeed:
    """One device kind's [speed] sub-table (see schemas/train.v1.json for each field's meaning)."""

    channels_last: bool
    bf16: bool
    compile: bool
    threads: int  # 0: the usable CPUs
    workers: int  # DataLoader worker processes where train.workers is -1

    @classmethod
    def of(cls, speed: dict[str, Any], device: torch.device) -> StepSpeed:
        """The sub-table of a resolved [speed] table for `device`'s kind (cuda, else cpu)."""
        return cls(**speed["cuda" if device.type == "cuda" else "cpu"])

    def intra_op_threads(self, processes: int = 1) -> int:
        """Threads per process: `threads`, or the usable CPUs shared among `processes` (torchrun's
        processes on one machine each see all of them)."""
        return self.threads or max(1, usable_cpus() // processes)

    def prepare(self, model: torch.nn.Module) -> torch.nn.Module:
        """`model` in this memory format (in place), and the module to call: compiled where set."""
        if self.channels_last:
            model.to(memory_format=torch.channels_last_3d)
        return torch.compile(model) if self.compile else model

    def input(self, x: torch.Tensor) -> torch.Tensor:
        """The network input [B,1,X,Y,Z] in this memory format."""
        return x.contiguous(memory_format=torch.channels_last_3d) if self.channels_last else x

    def autocast(self, device: torch.device) -> AbstractContextManager[Any]:
        return torch.autocast(device.type, dtype=torch.bfloat16, enabled=self.bf16)


CPU_DEFAULT = StepSpeed(**section_defaults("speed.cpu", "train"))
CUDA_DEFAULT = StepSpeed(**section_defaults("speed.cuda", "train"))
# the reference step
FLOAT32 = StepSpeed(channels_last=False, bf16=False, compile=False, threads=0, workers=0)
