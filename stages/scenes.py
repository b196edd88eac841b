"""scenes stage (paper §4 "Scene construction", §5.2; docs/design.md §6.4): cluttered trays with labels.

Per scene: draw objects, drop them into the tray in PyBullet, render T depth views (exact ray
casting of the same meshes, which agrees with PyBullet's renderer), add Kinect-style noise,
store uint16 depth, fuse TSDF snapshots from the stored depth, and move every object's tried
pairs into the scene with their physics verdict, scene free mask and visibility. The construction
without labels (`construct_scene`: drop, render, noise, fuse) also builds the evaluator's
held-out scenes.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import trimesh

from datagen.cameras import (
    camera_poses,
    depth_to_uint16,
    intrinsics,
    jittered_fov,
    kinect_noise,
    render_depth,
    uint16_to_depth,
)
from datagen.gripper import load_gripper
from datagen.meshes import unpack_parts
from datagen.scene_labels import (
    VALID,
    executable,
    object_surface,
    physics_verdict,
    scene_free_mask,
    scene_mesh,
    to_world,
)
from datagen.scene_sim import drop_objects
from datagen.seeding import draw_subset
from datagen.shards import Item
from datagen.stage import Inputs, ItemContext, Stage, WorkItem
from datagen.timing import timed
from datagen.tray import tray_mesh
from datagen.tsdf import fuse_snapshots, observed_surface


def plan(manifest: dict[str, Any], upstream: dict[str, list[str]]) -> list[WorkItem]:
    """Scene i has clutter level objects_per_scene[i % len]; its objects are drawn by `reads`."""
    p = manifest["scenes"]
    levels = p["objects_per_scene"]
    return [
        WorkItem(key=f"scene_{i:06d}", payload={"num_objects": levels[i % len(levels)]})
        for i in range(p["num_scenes"])
    ]


def reads(work: WorkItem, available: dict[str, list[str]], manifest: dict[str, Any]) -> dict[str, list[str]]:
    """The scene's objects, drawn from those whose every stage succeeded, in drop order.

    A stable draw (`draw_subset`): when an object joins the pool, only the scenes that draw it
    change; when one leaves, only those that had drawn it. The scene reads these objects' items
    of the objects, analyze and validate stages, and nothing else.
    """
    seed = manifest["dataset"]["seed"]
    drawn = draw_subset(seed, "scenes", work.key, available["validate"], work.payload["num_objects"])
    return {stage: drawn for stage in ("objects", "analyze", "validate")}


def scene_object(inputs: Inputs, key: str) -> dict[str, Any]:
    """Object `key` of the objects shards as `drop_objects` takes it (mesh, parts, mass, friction),
    and `surface` (vertices, faces) where the shard stores the surface the views render."""
    item = inputs.get("objects", key)
    ds, attrs = item["datasets"], item["attrs"]
    return {
        "key": key,
        "vertices": ds["vertices"],
        "faces": ds["faces"],
        "surface": (ds["surface/vertices"], ds["surface/faces"]) if "surface/faces" in ds else None,
        "parts": unpack_parts(ds["convex_parts/vertices"], ds["convex_parts/offsets"]),
        "primitive": json.loads(attrs["primitive"]) if attrs["primitive"] else None,
        "mass": attrs["mass"],
        "friction": attrs["friction"],
        "center_mass": np.asarray(attrs["center_mass"]),
    }


def _labels(
    ctx: ItemContext, meshes: list[trimesh.Trimesh], keys: list[str], poses: np.ndarray
) -> dict[str, np.ndarray]:
    """Every kept object's tried pairs in the world, with physics verdict and scene free mask.

    `meshes` are the kept objects' analysis meshes in their object frames, in `keys` order.
    """
    p = ctx.params
    gripper = load_gripper(ctx.manifest["analyze"]["gripper"])
    names = ("pair_object", "pair_index", "p1", "p2", "approach0", "physics", "object_free")
    columns: dict[str, list[np.ndarray]] = {name: [] for name in names}
    for i, key in enumerate(keys):
        grasps = ctx.inputs.get("analyze", key)["datasets"]
        trials = ctx.inputs.get("validate", key)["datasets"]
        verdict = physics_verdict(len(grasps["width"]), trials["pair"], trials["success"], p["physics_rule"])
        pairs = np.unique(trials["pair"])
        rotation = poses[i, :3, :3]
        p1 = to_world(poses[i], grasps["p1"][pairs])
        p2 = to_world(poses[i], grasps["p2"][pairs])
        a0 = grasps["approach0"][pairs].astype(np.float64) @ rotation.T
        columns["pair_object"].append(np.full(len(pairs), i, np.int16))
        columns["pair_index"].append(pairs.astype(np.int32))
        columns["p1"].append(p1)
        columns["p2"].append(p2)
        columns["approach0"].append(a0)
        columns["physics"].append(verdict[pairs])
        columns["object_free"].append(grasps["free"][pairs])
    num_approaches = ctx.manifest["analyze"]["num_approaches"]
    if not keys:  # every drawn object left the tray
        columns = {"pair_object": [np.zeros(0, np.int16)], "pair_index": [np.zeros(0, np.int32)]}
        columns |= {name: [np.zeros((0, 3))] for name in ("p1", "p2", "approach0")}
        columns |= {"physics": [np.zeros(0, np.int8)], "object_free": [np.zeros((0, num_approaches), bool)]}
    out = {name: np.concatenate(values) for name, values in columns.items()}
    objects = [(object_surface(m.vertices, m.faces), pose) for m, pose in zip(meshes, poses, strict=True)]
    free = scene_free_mask(
        gripper, objects, out["p1"], out["p2"], out["approach0"], out.pop("object_free"), out["pair_object"]
    )
    max_angle = np.radians(p["max_approach_angle_deg"])
    ok = executable(out["p1"], out["p2"], out["approach0"], num_approaches, max_angle) if len(free) else free
    out["scene_free"] = free
    out["label"] = (out["physics"] == VALID) & (free & ok).any(axis=1)
    for name in ("p1", "p2", "approach0"):
        out[name] = out[name].astype(np.float32)
    return out


def process(work: WorkItem, ctx: ItemContext) -> Item:
    return build_scene(work, ctx, {})


def construct_scene(
    objects: list[dict[str, Any]], rng: np.random.Generator, p: dict[str, Any], timings: dict[str, float]
) -> dict[str, Any]:
    """A scene without labels: drop `objects` (in this order) into the tray, render the views,
    add the depth noise, fuse the TSDF snapshots of the stored depth (paper §4, §5.2).

    `objects`: `scene_object` dicts with unique keys; `p`: the scene parameters of the [scenes]
    section (cameras, noise, volume, settle, snapshot_frames); `rng` is drawn in this order: the
    drop, then `observe_scene`'s draws. `timings` receives the seconds per phase (settle, render,
    noise, fuse). Returns `drop_scene`'s entries and `observe_scene`'s views and volumes.
    """
    dropped = drop_scene(objects, rng, p, timings)
    return {**dropped, **observe_scene(dropped["surfaces"], dropped["poses"], rng, p, timings)}


def drop_scene(
    objects: list[dict[str, Any]], rng: np.random.Generator, p: dict[str, Any], timings: dict[str, float]
) -> dict[str, Any]:
    """Drop `objects` (in this order) into the tray with `p`'s settle parameters (`drop_objects`).
    Returns the kept objects' `keys` (drop order), `poses` [K,4,4] object → world, analysis
    `meshes` and the `surfaces` the views render (object frame; the same surfaces in fewer faces
    where the objects shard stores one); `removed` keys and `settle_time`; `timings` receives
    settle."""
    settle = {**p["settle"], "drop_z": tuple(p["settle"]["drop_z"])}
    with timed(timings, "settle"):
        settled = drop_objects(objects, rng, settle=settle)
    keys, poses = settled["keys"], settled["poses"]
    by_key = {obj["key"]: obj for obj in objects}
    meshes = [trimesh.Trimesh(by_key[k]["vertices"], by_key[k]["faces"], process=False) for k in keys]
    surfaces = [
        mesh if by_key[k].get("surface") is None else trimesh.Trimesh(*by_key[k]["surface"], process=False)
        for k, mesh in zip(keys, meshes, strict=True)
    ]
    return {
        "keys": keys,
        "poses": poses,
        "meshes": meshes,
        "surfaces": surfaces,
        "removed": settled["removed"],
        "settle_time": float(settled["settle_time"]),
    }


def observe_scene(
    meshes: list[trimesh.Trimesh],
    poses: np.ndarray,
    rng: np.random.Generator,
    p: dict[str, Any],
    timings: dict[str, float],
) -> dict[str, Any]:
    """The views of objects `meshes` (object frame; the surfaces to render) at `poses` [K,4,4]
    (object → world) in the tray: camera poses, exact depth, noise, and the TSDF snapshots fused
    from the stored depth.

    `p`: as `construct_scene` takes it; `rng` is drawn in this order: the field of view, the
    camera poses, the noise. `timings` receives render, noise, fuse. Returns `fov`, `K` [3,3],
    `extrinsics` [T,4,4], `depth` [T,H,W] uint16 (0.1 mm), `truncation` (m), and `tsdf`,
    `weight` [S,X,Y,Z] (`datagen.tsdf.fuse_snapshots`).
    """
    fov = jittered_fov(rng, p["fov_deg"], p["fov_jitter_deg"])
    K = intrinsics(p["width"], p["height"], fov)
    extrinsics = camera_poses(
        rng, p["num_views"], radius=tuple(p["camera_radius"]), polar_deg=tuple(p["camera_polar_deg"])
    )
    world = scene_mesh(meshes, poses, [tray_mesh()])
    with timed(timings, "render"):
        depth = render_depth(world, extrinsics, K, p["width"], p["height"])
    with timed(timings, "noise"):
        if p["noise"]:
            depth = kinect_noise(
                depth, rng, K=K, disparity_step_px=p["disparity_step_px"], baseline=p["stereo_baseline"]
            )
        depth_u2 = depth_to_uint16(depth)
    # Fuse what is stored, so a user re-fusing the stored depth gets the same volumes.
    truncation = p["truncation_voxels"] * p["voxel_size"]
    with timed(timings, "fuse"):
        tsdf, weight = fuse_snapshots(
            uint16_to_depth(depth_u2),
            K,
            extrinsics,
            tuple(p["snapshot_frames"]),
            voxel=p["voxel_size"],
            origin=tuple(p["volume_origin"]),
            shape=tuple(p["volume_shape"]),
            truncation=truncation,
        )
    return {
        "fov": fov,
        "K": K,
        "extrinsics": extrinsics,
        "depth": depth_u2,
        "truncation": truncation,
        "tsdf": tsdf,
        "weight": weight,
    }


def build_scene(work: WorkItem, ctx: ItemContext, timings: dict[str, float]) -> Item:
    """One scene; `timings` receives the seconds spent per phase (settle, render, noise, fuse, labels)."""
    p = ctx.params
    drawn = ctx.reads["validate"]  # see `reads`
    objects = {key: scene_object(ctx.inputs, key) for key in sorted(drawn)}
    scene = construct_scene([objects[key] for key in drawn], ctx.rng, p, timings)
    keys, poses, meshes, tsdf, weight = (scene[k] for k in ("keys", "poses", "meshes", "tsdf", "weight"))
    with timed(timings, "labels"):
        labels = _labels(ctx, meshes, keys, poses)
    visible = (
        np.stack(
            [
                observed_surface(t, w, labels["p1"], p["volume_origin"], p["voxel_size"], p["visible_tsdf"])
                & observed_surface(t, w, labels["p2"], p["volume_origin"], p["voxel_size"], p["visible_tsdf"])
                for t, w in zip(tsdf, weight, strict=True)
            ],
            axis=1,
        )
        if len(labels["p1"])
        else np.zeros((0, len(tsdf)), bool)
    )
    datasets = {
        "object_ids": np.array(keys, dtype="S"),
        "object_poses": poses,
        "intrinsics": scene["K"],
        "extrinsics": scene["extrinsics"],
        "depth": scene["depth"],
        "tsdf": tsdf,
        "weight": weight,
        "snapshot_frames": np.asarray(p["snapshot_frames"], np.int16),
        "visible": visible,
        **labels,
    }
    attrs = {
        "volume_origin": list(map(float, p["volume_origin"])),
        "voxel_size": p["voxel_size"],
        "truncation": scene["truncation"],
        "fov_deg": scene["fov"],
        "removed_objects": json.dumps(scene["removed"]),
        "settle_time": scene["settle_time"],
        "num_pairs": int(len(labels["label"])),
        "num_positive": int(labels["label"].sum()),
    }
    return {"datasets": datasets, "attrs": attrs}


STAGE = Stage(
    name="scenes",
    directory="scenes",
    schema="datagen.scenes",
    schema_version=1,
    group="scenes",
    inputs=("objects", "analyze", "validate"),
    keyed_inputs=False,
    plan=plan,
    process=process,
    reads=reads,
)
