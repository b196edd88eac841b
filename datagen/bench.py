"""`datagen bench STAGE`: throughput of a stage on this machine, one core, next to its raw parts."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core, before numpy and Open3D start their pools

from datagen.objectsets import build_object, enumerate_set  # noqa: E402

_OBJECT_PARAMS = {
    "max_edge": 0.003,
    "max_faces": 200_000,
    "max_input_faces": 5_000_000,
    "density": 150.0,
    "friction": 1.0,
    "vhacd_resolution": 50_000,
    "vhacd_max_hulls": 32,
}


def bench_objects() -> str:
    """objects/s for primitives (one per family) and for meshes needing V-HACD (household, procedural)."""
    lines = ["bench objects (one core, default parameters: 3 mm edges, V-HACD resolution 50k)"]
    cases = [
        ("primitives", {"name": "p", "builtin": "primitives", "families": [], "limit": 8}),
        ("household", {"name": "h", "builtin": "household", "families": [], "limit": 0}),
        ("procedural", {"name": "r", "builtin": "procedural", "families": [], "limit": 4}),
    ]
    for label, spec in cases:
        spec = {"folder": "", "scale": 1.0, "fit_middle_extent": 0.0, **spec}
        sources = enumerate_set(spec, Path.cwd())
        started = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            for source in sources:
                build_object(source, work_dir=Path(tmp), **_OBJECT_PARAMS)
        seconds = time.perf_counter() - started
        lines.append(
            f"  {label:11s} {len(sources):3d} objects in {seconds:6.2f} s: "
            f"{len(sources) / seconds:6.2f} objects/s"
        )
    return "\n".join(lines)


def bench_analyze() -> str:
    from datagen.bench_analyze import format_benchmark, run_benchmark

    return format_benchmark(run_benchmark())


def bench_validate() -> str:
    from datagen.bench_validate import format_benchmark, run_benchmark

    return format_benchmark(run_benchmark())


BENCHES = {"objects": bench_objects, "analyze": bench_analyze, "validate": bench_validate}


def run_bench(stage: str) -> str:
    return BENCHES[stage]()
