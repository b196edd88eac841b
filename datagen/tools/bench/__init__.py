"""`datagen bench STAGE`: throughput of a stage on this machine, one core, next to its raw parts.

One module per benchmark (`objects`, `analyze`, `validate`, `scenes`, `loader`, `detect`, `train`,
`gsr`), each with a `bench()` that returns its table; `run_bench` sets up the process (one BLAS
and OpenMP thread, pinned to one CPU; `train` sets its threads per measurement on the CPUs given
instead; malloc keeping freed memory, as a run's shards do: `datagen.pipeline.heap`) before it
imports the benchmark, so importing this package changes nothing.
"""

from __future__ import annotations

from importlib import import_module

from datagen.pipeline.heap import keep_freed_memory
from datagen.timing import one_core

BENCHES = ("objects", "analyze", "validate", "scenes", "loader", "detect", "train", "gsr")


def run_bench(
    stage: str,
    directory: str = "data/quickstart",
    engine: str = "mujoco",
    batches: tuple[int, ...] | None = None,
) -> str:
    """The table of benchmark `stage` (one of `BENCHES`); `directory`: the dataset that `loader`
    and `train` read; `engine` and `batches`: the physics engine `validate` measures
    (``mujoco_warp``: both engines by batch size)."""
    if stage not in BENCHES:
        raise KeyError(f"unknown benchmark {stage!r} (known: {', '.join(BENCHES)})")
    if stage == "train":  # its threads lever needs every CPU given; its baseline sets one thread
        from datagen.cpn import require_torch

        require_torch()
    else:
        one_core()
    keep_freed_memory()
    module = import_module(f"datagen.tools.bench.{stage}")
    if stage == "validate":
        return module.bench(engine, batches)
    return module.bench(directory) if stage in ("loader", "train") else module.bench()
