"""`datagen bench scenes`: CPU seconds per training scene by phase, each next to the raw cost of its
library on the same scene."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one BLAS/OpenMP thread, set before numpy starts its pools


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


def bench(num_objects: int = 20) -> str:
    """CPU seconds of this process per 20-object, 20-view, 4-snapshot scene on one core, by phase,
    each next to the raw cost of its library in the same run.

    The scene is built five times: the figures are the medians of builds 2-4 (each phase's and
    the total's, with the total's range), whose objects' hierarchies, hulls and tried pairs a
    worker keeps from earlier scenes (`datagen.memo`); the first build's total and label time are
    printed beside them, and each phase of a fifth build of the same scene at ``speedups = 0``
    (as scenes were built before that [scenes] key). Raw costs on the
    same scene: the drop with every fall simulated, Embree's ray casting and PyBullet's
    TinyRenderer of the same views (and the share of pixels the three agree on within 1 mm), the
    noise's random draws alone, Open3D's integrate of the fused frames alone.
    """
    from datagen.pipeline.manifest import load_manifest
    from datagen.pipeline.registry import get_stage
    from datagen.pipeline.runner import run
    from datagen.pipeline.shards import write_shard
    from datagen.pipeline.stage import Inputs, WorkItem
    from datagen.scenes.build import LabelParams
    from datagen.scenes.construct import SceneParams

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "m.toml"
        path.write_text(_SCENE_INPUTS)
        manifest = load_manifest(path)
        started = time.process_time()
        record = run(manifest, Path(tmp) / "d", stages=["objects", "analyze", "validate"], progress=False)
        inputs_s = time.process_time() - started
        deps = ("objects", "analyze", "validate")
        inputs = Inputs(
            directory=record.directory,
            locations={d: {k: s["path"] for k, s in record.item_locations(d).items()} for d in deps},
            schemas={d: (get_stage(d).schema, get_stage(d).schema_version) for d in deps},
        )
        # A worker's first scene builds each object's free-mask hierarchy (cold); later scenes
        # reuse it (warm, the steady state of a run: objects recur across scenes).
        scene, labelling = SceneParams.from_table(manifest["scenes"]), LabelParams.from_manifest(manifest)
        work = WorkItem("bench", {"num_objects": num_objects})
        available = {d: sorted(inputs.locations[d]) for d in deps}
        drawn = get_stage("scenes").item_reads(work, available, manifest)["validate"]
        builds = _scene_builds(drawn, inputs, scene, labelling)
        item, totals, total, timings = (builds[k] for k in ("item", "totals", "total", "timings"))
        (cold_total, cold), (before_total, before), other = builds["cold"], builds["before"], builds["other"]
        started = time.process_time()
        shard = write_shard(Path(tmp) / "scene.h5", group="scenes", items={"bench": item}, attrs={})
        write_s, size_mb = time.process_time() - started, shard.stat().st_size / 1e6
        raw = _raw_costs(item, drawn, inputs, scene)
        inputs.close()
    ds, at = item["datasets"], item["attrs"]
    height, width = ds["depth"].shape[1:]
    raw_text = {
        "settle": f"every fall simulated: {raw['drop']:.2f} s; simulated "
        f"{at['settle_time']:.1f} s of drops here, {raw['drop_time']:.1f} s there",
        "render": f"Embree ray casting {raw['raycast']:.2f} s, PyBullet TinyRenderer "
        f"{raw['pybullet']:.2f} s; "
        f"within 1 mm of the ray caster: {raw['agree_raycast']:.4%} of pixels (TinyRenderer "
        f"{raw['agree_pybullet']:.2%})",
        "noise": f"its random draws alone (4 float32 uniforms a pixel): {raw['draws']:.2f} s",
        "fuse": f"Open3D UniformTSDFVolume.integrate of the {raw['frames']} frames alone: "
        f"{raw['integrate']:.2f} s",
        "labels": f"first scene of a worker (hierarchies, hulls, reads): {cold['labels']:.2f} s",
    }
    lines = [
        f"bench scenes (one core; CPU seconds of this process, which other processes do not inflate): "
        f"{len(ds['object_ids'])} objects kept of {num_objects}, {len(ds['extrinsics'])} views "
        f"{width}x{height}, {len(ds['tsdf'])} snapshots, {len(ds['label'])} pairs",
        f"  inputs (objects, analyze, validate of 24 primitives) built in {inputs_s:.1f} s",
        f"  scene total {total:.2f} s (median of 3 builds, {min(totals):.2f}-{max(totals):.2f} s; first "
        f"scene of a worker {cold_total:.2f} s; same content every time: {builds['same']}; speedups 0: "
        f"{before_total:.2f} s)",
    ]
    lines += [
        f"  {phase:<7}{seconds:6.2f} s {seconds / total:4.0%}   speedups 0: {before[phase]:5.2f} s   "
        f"raw: {raw_text[phase]}"
        for phase, seconds in timings.items()
    ]
    before_other = before_total - sum(before.values())
    lines += [
        f"  other  {other:6.2f} s {other / total:4.0%}   speedups 0: {before_other:5.2f} s   "
        "(objects' items, posed meshes, visibility)",
        f"  scene shard on disk: {size_mb:.2f} MB, written (gzip) in {write_s:.2f} s, which a run adds to a "
        "scene's CPU",
    ]
    return "\n".join(lines)


def _scene_builds(drawn: list[str], inputs: Any, scene: Any, labelling: Any) -> dict[str, Any]:
    """The five builds of the bench scene (objects `drawn` of `inputs`, SceneParams `scene`,
    LabelParams `labelling`; see `bench`), CPU seconds: the first's (cold) total and phases, the
    medians of builds 2-4 (``total`` and ``timings`` per phase, ``other``; ``totals`` each), the
    fifth's at ``speedups = 0``, the second's item, and whether every item was the first's."""
    import dataclasses

    import numpy as np

    from datagen.scenes.build import build_scene
    from datagen.seeding import item_rng
    from datagen.timing import cpu_seconds

    runs = []
    with cpu_seconds():
        for params in (scene, scene, scene, scene, dataclasses.replace(scene, speedups=0)):
            timings: dict[str, float] = {}
            started = time.process_time()
            item = build_scene(drawn, inputs, item_rng(1, "scenes", "bench"), params, labelling, timings)
            runs.append((time.process_time() - started, timings, item))
    (cold_total, cold, first), *warm, (before_total, before, _) = runs
    # the median build of a machine whose speed drifts by ±15 % from one second to the next
    totals = [run[0] for run in warm]
    return {
        "cold": (cold_total, cold),
        "before": (before_total, before),
        "totals": totals,
        "total": float(np.median(totals)),
        "timings": {phase: float(np.median([run[1][phase] for run in warm])) for phase in warm[0][1]},
        "other": float(np.median([run[0] - sum(run[1].values()) for run in warm])),
        "item": warm[0][2],
        "same": all(
            np.array_equal(first["datasets"][k], v) for *_, b in warm for k, v in b["datasets"].items()
        ),
    }


def _raw_costs(item: dict, drawn: list[str], inputs: Any, scene: Any) -> dict[str, Any]:
    """CPU seconds of the libraries alone on the scene `item` built with `scene` (SceneParams;
    see `bench`)."""
    import numpy as np
    import trimesh

    from datagen.geometry.tray import tray_mesh
    from datagen.scenes.cameras import raycast_depth, render_depth, render_depth_pybullet
    from datagen.scenes.construct import render_surface, scene_object
    from datagen.scenes.drop import drop_objects
    from datagen.scenes.labels import scene_mesh
    from datagen.seeding import item_rng

    ds = item["datasets"]
    out: dict[str, Any] = {}
    objects = {key: scene_object(inputs, key) for key in drawn}
    started = time.process_time()
    rng = item_rng(1, "scenes", "bench")
    dropped = drop_objects([objects[key] for key in drawn], rng, settle=scene.settle, closed_form_fall=False)
    out["drop"], out["drop_time"] = time.process_time() - started, dropped["settle_time"]
    surfaces = []
    for key in ds["object_ids"]:
        obj = objects[key.decode()]
        analysis = trimesh.Trimesh(obj["vertices"], obj["faces"], process=False)
        surfaces.append(render_surface(obj, analysis, scene.speedups))
    world = scene_mesh(surfaces, ds["object_poses"], [tray_mesh()])
    height, width = ds["depth"].shape[1:]
    views = (ds["extrinsics"], ds["intrinsics"], width, height)
    ours = render_depth(world, *views)
    for name, renderer in (("raycast", raycast_depth), ("pybullet", render_depth_pybullet)):
        started = time.process_time()
        depth = renderer(world, *views)
        out[name] = time.process_time() - started
        out[f"agree_{name}"] = float((np.abs(depth - ours) <= 1e-3).mean())
    rng = np.random.default_rng(0)
    uniforms = np.empty(4 * width * height, np.float32)
    started = time.process_time()
    for _ in range(len(ds["extrinsics"])):
        rng.random(dtype=np.float32, out=uniforms)
    out["draws"] = time.process_time() - started
    out["integrate"], out["frames"] = _raw_integration(item)
    return out


def _raw_integration(item: dict) -> tuple[float, int]:
    """CPU seconds of Open3D's own integrate calls alone for a scene's fused frames (no snapshots)."""
    import numpy as np

    from datagen.scenes.cameras import uint16_to_depth
    from datagen.scenes.tsdf import open3d_integration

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
    started = time.process_time()
    for n in range(frames):
        volume.integrate(images[n], intrinsic, np.linalg.inv(ds["extrinsics"][n]))
    return time.process_time() - started, frames
