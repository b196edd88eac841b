"""`datagen bench STAGE`: throughput of a stage on this machine, one core, next to its raw parts."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one BLAS/OpenMP thread, set before numpy starts its pools

from datagen.objectsets import build_object, enumerate_set, object_defaults  # noqa: E402


def bench_objects() -> str:
    """objects/s for primitives (one per family) and for meshes needing a decomposition (household,
    procedural); then the decompositions' fidelity and cost per set (`datagen.bench_decomposition`)."""
    from datagen.bench_decomposition import format_fidelity, run_fidelity

    params = object_defaults()
    lines = [
        f"bench objects (one core, manifest defaults: {params['max_edge'] * 1000:g} mm edges, "
        f"{params['decomposition']} decomposition)"
    ]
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
                build_object(source, work_dir=Path(tmp), **params)
        seconds = time.perf_counter() - started
        lines.append(
            f"  {label:11s} {len(sources):3d} objects in {seconds:6.2f} s: "
            f"{len(sources) / seconds:6.2f} objects/s"
        )
    lines += ["", "decomposition fidelity and cost per object, both methods in this run:", ""]
    lines.append(format_fidelity(run_fidelity()))
    return "\n".join(lines)


def bench_analyze() -> str:
    from datagen.bench_analyze import format_benchmark, run_benchmark

    return format_benchmark(run_benchmark())


def bench_validate() -> str:
    from datagen.bench_validate import format_benchmark, run_benchmark

    return format_benchmark(run_benchmark())


_SCENE_INPUTS = """
[dataset]
name = "bench-scenes"
seed = 1
stages = ["objects", "analyze", "validate", "scenes"]

[[objects.sets]]
name = "p"
builtin = "primitives"
limit = 24

[validate]
max_positives = 16
negative_fraction = 0.002
"""


def bench_scenes(num_objects: int = 20) -> str:
    """Seconds per 20-object, 20-view, 4-snapshot scene on one core, split by phase.

    The scene is built twice: the figures are the second build's, whose objects' free-mask
    hierarchies a worker keeps from earlier scenes (`scene_labels.object_surface`); the first
    build's total and label time are printed beside them.

    Next to them, in the same run: PyBullet's renderer on the same scene and views (the raw cost of
    rendering) and the shard size of the scene on disk.
    """
    import numpy as np
    import trimesh

    from datagen.cameras import render_depth_pybullet
    from datagen.manifest import load_manifest
    from datagen.runner import run
    from datagen.scene_labels import scene_mesh
    from datagen.seeding import item_rng
    from datagen.shards import write_shard
    from datagen.stage import Inputs, ItemContext, WorkItem
    from datagen.stages import get_stage
    from datagen.stages.scenes import build_scene
    from datagen.tray import tray_mesh

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "m.toml"
        path.write_text(_SCENE_INPUTS)
        manifest = load_manifest(path)
        started = time.perf_counter()
        record = run(manifest, Path(tmp) / "d", stages=["objects", "analyze", "validate"], progress=False)
        inputs_s = time.perf_counter() - started
        deps = ("objects", "analyze", "validate")
        inputs = Inputs(
            directory=record.directory,
            locations={d: {k: s["path"] for k, s in record.item_locations(d).items()} for d in deps},
            schemas={d: (get_stage(d).schema, get_stage(d).schema_version) for d in deps},
        )
        # Twice: a worker's first scene builds each object's free-mask hierarchy (cold); later
        # scenes reuse it (warm, the steady state of a run: objects recur across scenes).
        runs = []
        for _ in range(2):
            work = WorkItem("bench", {"num_objects": num_objects})
            available = {d: sorted(inputs.locations[d]) for d in deps}
            reads = get_stage("scenes").item_reads(work, available, manifest)
            ctx = ItemContext(manifest["scenes"], manifest, item_rng(1, "scenes", "bench"), inputs, reads)
            timings: dict[str, float] = {}
            started = time.perf_counter()
            item = build_scene(work, ctx, timings)
            runs.append((time.perf_counter() - started, timings, item))
        (cold_total, cold, first), (total, timings, item) = runs
        same = all(np.array_equal(first["datasets"][k], v) for k, v in item["datasets"].items())
        ds = item["datasets"]
        shard = write_shard(Path(tmp) / "scene.h5", group="scenes", items={"bench": item}, attrs={})
        size_mb = shard.stat().st_size / 1e6
        meshes = []
        for key in ds["object_ids"]:
            obj = inputs.get("objects", key.decode())["datasets"]
            meshes.append(trimesh.Trimesh(obj["vertices"], obj["faces"], process=False))
        inputs.close()
        world = scene_mesh(meshes, ds["object_poses"], [tray_mesh()])
        height, width = ds["depth"].shape[1:]
        started = time.perf_counter()
        render_depth_pybullet(world, ds["extrinsics"], ds["intrinsics"], width, height)
        pybullet_s = time.perf_counter() - started
        integrate_s, integrated = _raw_integration(item)
    lines = [
        f"bench scenes (one core): {len(ds['object_ids'])} objects kept of {num_objects}, "
        f"{len(ds['extrinsics'])} views {width}x{height}, {len(ds['tsdf'])} snapshots, "
        f"{len(ds['label'])} pairs",
        f"  inputs (objects, analyze, validate of 24 primitives) built in {inputs_s:.1f} s",
        f"  scene total {total:.2f} s: "
        + ", ".join(f"{phase} {seconds:.2f} s ({seconds / total:.0%})" for phase, seconds in timings.items()),
        f"  first scene of a worker (hierarchies of its objects built): {cold_total:.2f} s, labels "
        f"{cold['labels']:.2f} s ({cold['labels'] / cold_total:.0%}); same content both times: {same}",
        f"  raw PyBullet TinyRenderer on the same scene and views: {pybullet_s:.2f} s",
        f"  raw Open3D UniformTSDFVolume.integrate of the same {integrated} frames: {integrate_s:.2f} s",
        f"  scene shard on disk: {size_mb:.2f} MB",
    ]
    return "\n".join(lines)


def _raw_integration(item: dict) -> tuple[float, int]:
    """Seconds of Open3D's own integrate calls alone for a scene's fused frames (no snapshots)."""
    import numpy as np

    from datagen.cameras import uint16_to_depth
    from datagen.tsdf import open3d_integration

    ds, at = item["datasets"], item["attrs"]
    depth = uint16_to_depth(ds["depth"])
    frames = int(ds["snapshot_frames"][-1])
    volume, intrinsic, frame = open3d_integration(
        ds["intrinsics"],
        depth.shape[1:],
        float(at["voxel_size"]),
        at["volume_origin"],
        max(ds["tsdf"].shape[1:]),
        float(at["truncation"]),
    )
    images = [frame(depth[n]) for n in range(frames)]
    started = time.perf_counter()
    for n in range(frames):
        volume.integrate(images[n], intrinsic, np.linalg.inv(ds["extrinsics"][n]))
    return time.perf_counter() - started, frames


def bench_loader(directory: str = "data/quickstart", num_pairs: int = 512, repeat: int = 5) -> str:
    """Training items/s from a dataset's samples shards on one core: the numpy iterator, the
    PyTorch Dataset (if torch is installed), and the raw h5py read of the TSDF alone."""
    import h5py
    import numpy as np

    from datagen.loaders import iter_samples, sample_index, torch_dataset, training_item

    index = sample_index(Path(directory))
    if not index:
        return f"bench loader: no samples under {directory}; run the quickstart first"
    rng = np.random.default_rng(0)
    started = time.perf_counter()
    count = 0
    for _ in range(repeat):
        for _, sample in iter_samples(Path(directory)):
            training_item(sample, num_pairs, rng)
            count += 1
    loader_s = time.perf_counter() - started
    files = {path: h5py.File(path) for path, _ in index}
    started = time.perf_counter()
    for _ in range(repeat):
        for path, key in index:
            files[path]["samples"][key]["tsdf"][()]
    raw_s = time.perf_counter() - started
    for f in files.values():
        f.close()
    with h5py.File(index[0][0]) as f:
        tsdf = f["samples"][index[0][1]]["tsdf"]
        layout = f"{tsdf.compression or 'uncompressed'} {tsdf.dtype} {tsdf.shape}"
    lines = [
        f"bench loader ({directory}, one core, {len(index)} samples x {repeat}, {num_pairs} pairs each, "
        f"TSDF {layout})",
        f"  numpy iterator (iter_samples + training_item): {count / loader_s:.0f} items/s",
    ]
    try:
        dataset = torch_dataset(Path(directory), split=None, num_pairs=num_pairs)
    except ImportError:
        lines.append("  torch Dataset: torch not installed")
    else:
        started = time.perf_counter()
        for _ in range(repeat):
            for i in range(len(dataset)):
                dataset[i]
        lines.append(f"  torch Dataset (__getitem__): {count / (time.perf_counter() - started):.0f} items/s")
    lines.append(f"  raw h5py read of the TSDF alone (files open): {count / raw_s:.0f} items/s")
    return "\n".join(lines)


def bench_detect() -> str:
    from datagen.evaluation.bench import format_benchmark, run_benchmark

    return format_benchmark(run_benchmark())


def bench_train(directory: str = "data/quickstart") -> str:
    """CPN training and inference throughput (needs torch; `datagen.cpn.bench`)."""
    from datagen.cpn import require_torch

    require_torch()
    from datagen.cpn.bench import bench_train as run

    return run(directory)


def bench_gsr() -> str:
    from datagen.evaluation.bench_gsr import format_benchmark, run_benchmark

    return format_benchmark(run_benchmark())


BENCHES = {
    "objects": bench_objects,
    "analyze": bench_analyze,
    "validate": bench_validate,
    "scenes": bench_scenes,
    "loader": bench_loader,
    "detect": bench_detect,
    "train": bench_train,
    "gsr": bench_gsr,
}


def one_core() -> None:
    """Pin this process to one CPU: Open3D's ray casting and TSDF fusion run on a thread pool
    sized by the CPUs a process may use, which the thread variables above do not reach."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})


def run_bench(stage: str, directory: str = "data/quickstart") -> str:
    one_core()
    return BENCHES[stage](directory) if stage in ("loader", "train") else BENCHES[stage]()
