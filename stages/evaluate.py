"""evaluate stage (paper §5, Table 1): one grasp attempt on each held-out scene.

Per attempt: draw the scene's objects from its object set, build the scene with the scenes stage's
machinery without labels (`construct_scene`: drop, noisy views, fused TSDF), detect one grasp on
the fused volume with the evaluation's scorer (`datagen.evaluation.detect`), measure it against
the true scene (`datagen.evaluation.metrics`: AS, CFR), then re-settle the scene in MuJoCo and
execute the grasp there (`datagen.evaluation.execute`: GSR). It runs from an evaluation manifest
(`datagen evaluate`, resolved by `datagen.evaluation.manifest`), never in a dataset.

Its random draws (objects, drop, cameras, noise) come from SeedSequence(seed, "evaluate", key)
and the random scorer's from SeedSequence(seed, "evaluate.scorer", key): the scenes do not depend
on the scorer, so evaluations with the same seed compare scorers on the same scenes, and a
training dataset (stage "scenes") with the same seed never builds one of them.
"""

from __future__ import annotations

import json
from collections import Counter
from typing import Any

import numpy as np
from datagen.stages.scenes import construct_scene, scene_object

from datagen.errors import ItemError, ManifestError
from datagen.evaluation.detect import DetectParams, Grasp, detect_grasp
from datagen.evaluation.execute import (
    ATTEMPT_REASONS,
    Attempt,
    ExecuteSetup,
    Settled,
    contact_name,
    execute_grasp,
    settle_scene,
)
from datagen.evaluation.metrics import MetricParams, TrueScene
from datagen.evaluation.scorers import make_scorer
from datagen.gripper import Gripper, load_gripper
from datagen.physics import ObjectSpec
from datagen.seeding import item_rng
from datagen.shards import Item
from datagen.stage import ItemContext, Stage, WorkItem
from datagen.timing import timed

SCORER_DOMAIN = "evaluate.scorer"


def attempt_key(object_set: str, clutter: int, scene: int) -> str:
    """Item key of the attempt on scene `scene` of the cell (object set, clutter level)."""
    return f"{object_set}.n{clutter:02d}.{scene:05d}"


def cells(manifest: dict[str, Any], upstream: dict[str, list[str]]) -> list[tuple[str, int]]:
    """The (object set, clutter level) cells of an evaluation, in the manifest's order; a set
    without planned objects is a ManifestError."""
    p = manifest["evaluate"]
    for name in p["sets"]:
        if not any(key.startswith(name + ".") for key in upstream["objects"]):
            raise ManifestError(f"evaluation set {name!r} has no objects")
    return [(name, level) for name in p["sets"] for level in p["clutter"]]


def plan(manifest: dict[str, Any], upstream: dict[str, list[str]]) -> list[WorkItem]:
    """Attempts by object set, clutter level and scene index, in the manifest's order."""
    return [
        WorkItem(attempt_key(name, level, i), {"set": name, "clutter": level, "scene": i})
        for name, level in cells(manifest, upstream)
        for i in range(manifest["evaluate"]["scenes_per_cell"])
    ]


def draw_objects(pool: int, count: int, rng: np.random.Generator, repeat: bool) -> np.ndarray:
    """Indices into a pool of `pool` objects, in drop order: `count` distinct ones when the pool
    has them (the scenes stage's draw); otherwise whole permutations of the pool and a partial one
    (`repeat`), or the pool once."""
    if count <= pool:
        return rng.choice(pool, count, replace=False)
    if not repeat:
        return rng.choice(pool, pool, replace=False)
    full, rest = divmod(count, pool)
    return np.concatenate(
        [rng.permutation(pool) for _ in range(full)] + [rng.choice(pool, rest, replace=False)]
    )


def scene_params(scene: dict[str, Any]) -> dict[str, Any]:
    """The [scene] table as `construct_scene` takes it: one snapshot of the first `snapshot` views."""
    return {**scene, "snapshot_frames": [scene["snapshot"] or scene["num_views"]]}


def cell_objects(
    name: str, clutter: int, ctx: ItemContext, repeat: bool
) -> tuple[list[dict[str, Any]], dict[str, str]]:
    """The objects of a scene of cell (set `name`, `clutter`), drawn from `ctx.rng`, as
    `construct_scene` takes them (in drop order), and the object key of each instance label (a
    repeated object's instances are labelled '<key>#<n>')."""
    pool = sorted(k for k in ctx.inputs.locations["objects"] if k.startswith(name + "."))
    if not pool:
        raise ItemError(f"object set {name!r} has no objects that were built")
    drawn = draw_objects(len(pool), clutter, ctx.rng, repeat)
    loaded = {pool[i]: scene_object(ctx.inputs, pool[i]) for i in sorted(set(drawn.tolist()))}
    copies: Counter[str] = Counter()
    objects, object_of = [], {}
    for i in drawn:
        key = pool[i]
        label = key if copies[key] == 0 else f"{key}#{copies[key]}"  # repeated objects: instances
        copies[key] += 1
        objects.append({**loaded[key], "key": label})
        object_of[label] = key
    return objects, object_of


def process(work: WorkItem, ctx: ItemContext) -> Item:
    p = ctx.params
    rng = ctx.rng
    name = work.payload["set"]
    objects, object_of = cell_objects(name, work.payload["clutter"], ctx, p["repeat_objects"])
    timings: dict[str, float] = {}
    scene = construct_scene(objects, rng, scene_params(p["scene"]), timings)
    origin, voxel = p["scene"]["volume_origin"], p["scene"]["voxel_size"]
    gripper = load_gripper(p["gripper"])
    scorer = make_scorer(p["scorer"], item_rng(ctx.manifest["dataset"]["seed"], SCORER_DOMAIN, work.key))
    tsdf, weight = scene["tsdf"][0], scene["weight"][0]
    detection = detect_grasp(tsdf, weight, origin, voxel, scorer, gripper, DetectParams(**p["detect"]))
    timings |= detection.timings
    kept = [object_of[k] for k in scene["keys"]]
    with timed(timings, "metrics"):
        truth = TrueScene(scene["meshes"], scene["poses"])
        attrs, datasets = _measure(truth, gripper, detection.grasp, kept, p)
    datasets |= {
        "object_ids": np.array(kept, dtype="S"),
        "object_poses": scene["poses"],
        "intrinsics": scene["K"],
        "extrinsics": scene["extrinsics"],
    }
    if p["execute"]["enabled"]:
        setup = ExecuteSetup.from_manifest(p["execute"], p["gripper"])
        objects = [ObjectSpec.from_item(ctx.inputs.get("objects", key), name=key) for key in kept]
        settled = settle_scene(objects, scene["keys"], scene["poses"], setup, timings)
        attempt = None
        if detection.grasp is not None:
            with timed(timings, "execute"):
                grasp = detection.grasp
                attempt = execute_grasp(
                    settled.scene,
                    grasp.pose,
                    grasp.opening,
                    setup.params,
                    setup.protocol,
                    TrueScene(scene["meshes"], settled.poses),
                    setup.gripper,
                )
        execution = execution_record(settled, attempt, kept)
    else:
        execution = execution_record(None, None, kept)
    attrs |= execution["attrs"]
    datasets |= execution["datasets"]
    if p["keep_volume"]:
        datasets |= {"tsdf": tsdf, "weight": weight}
    attrs |= {
        "object_set": name,
        "clutter": work.payload["clutter"],
        "scene": work.payload["scene"],
        "attempt": 0,
        "removed_objects": json.dumps([object_of[k] for k in scene["removed"]]),
        "settle_time": scene["settle_time"],
        "fov_deg": scene["fov"],
        "views_fused": scene_params(p["scene"])["snapshot_frames"][0],
        "volume_origin": list(map(float, origin)),
        "voxel_size": voxel,
        "truncation": scene["truncation"],
        "candidates": json.dumps(detection.counts, sort_keys=True),
        "timings": json.dumps({k: round(v, 6) for k, v in timings.items()}, sort_keys=True),
    }
    return {"datasets": datasets, "attrs": attrs}


def _measure(
    truth: TrueScene, gripper: Gripper, grasp: Grasp | None, kept: list[str], p: dict[str, Any]
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The metrics attributes and grasp datasets of an attempt (NaN and False where none was
    found); `kept`: the object key of each object of `truth`."""
    nan3 = np.full((2, 3), np.nan)
    if grasp is None:
        attrs = {"found": False, "opening": np.nan, "width": np.nan, "score": np.nan, "as_score": np.nan}
        attrs |= {f"collides_{k}": False for k in ("objects", "tray", "ground")}
        attrs |= {"collision_free": False, "collision_free_tray_exempt": False}
        attrs |= {"grasped_object": -1, "grasped_distance": np.nan, "grasped_key": ""}
        return attrs, {"grasp_pose": np.full((4, 4), np.nan), "contacts": nan3, "true_contacts": nan3}
    antipodal = truth.antipodal(grasp.pose, grasp.opening, MetricParams(**p["metrics"]))
    hit = truth.collisions(gripper, grasp.pose, grasp.opening)
    nearest, distance = truth.nearest_object(grasp.pose[:3, 3])
    attrs = {"found": True, "opening": grasp.opening, "width": grasp.width, "score": grasp.score}
    attrs |= {"as_score": antipodal["as"], **{f"collides_{k}": v for k, v in hit.items()}}
    attrs |= {"collision_free": not any(hit.values()), "collision_free_tray_exempt": not hit["objects"]}
    attrs |= {"grasped_object": nearest, "grasped_distance": distance, "grasped_key": kept[nearest]}
    datasets = {
        "grasp_pose": grasp.pose,
        "contacts": np.stack([grasp.p1, grasp.p2]),
        "true_contacts": antipodal["contacts"],
    }
    return attrs, datasets


def execution_record(settled: Settled | None, attempt: Attempt | None, kept: list[str]) -> dict[str, Any]:
    """The execution's attributes and datasets of an attempt (schemas/evaluation.v2.json):
    `settled` None when execution is off (no datasets), `attempt` None when nothing was executed
    (no grasp found); `kept`: the key of each object."""
    nan = float("nan")
    attempt_attrs = {
        "executed": attempt is not None,
        "success": bool(attempt and attempt.success),
        "success_gap": bool(attempt and attempt.success_gap),
        "reason": attempt.reason if attempt else "",
        "approach_contact": bool(attempt and attempt.approach_contact),
        "approach_contact_with": contact_name(attempt.approach_contact_with, kept) if attempt else "",
    }
    fields = (
        "approach_contact_distance",
        "rise",
        "motion_linear",
        "motion_angular",
        "finger_gap",
        "closing_time",
    )
    names = ("approach_contact_distance", "object_rise", "object_motion_linear", "object_motion_angular")
    names += ("finger_gap", "closing_time")
    attempt_attrs |= {
        name: getattr(attempt, f) if attempt else nan for name, f in zip(names, fields, strict=True)
    }
    for name, index in (("executed_object", "grasped"), ("held_object", "held")):
        attempt_attrs[name] = getattr(attempt, index) if attempt else -1
    attempt_attrs["executed_key"] = kept[attempt.grasped] if attempt and attempt.grasped >= 0 else ""
    if settled is None:
        attempt_attrs |= {"resettle_time": nan, "resettle_at_rest": False}
        attempt_attrs |= {"resettle_drift_max": nan, "resettle_turn_max": nan}
        return {"attrs": attempt_attrs, "datasets": {}}
    attempt_attrs |= {"resettle_time": settled.time, "resettle_at_rest": settled.at_rest}
    attempt_attrs["resettle_drift_max"] = float(settled.drift.max()) if len(kept) else nan
    attempt_attrs["resettle_turn_max"] = float(settled.turn.max()) if len(kept) else nan
    datasets = {
        "resettled_poses": settled.poses,
        "resettle_drift": settled.drift,
        "resettle_turn": settled.turn,
    }
    k = len(kept)
    datasets |= {
        "phase_object_poses": (attempt.phase_poses if attempt else np.full((3, k, 4, 4), np.nan)).astype(
            np.float32
        ),
        "phase_hand_poses": (attempt.phase_hand if attempt else np.full((3, 4, 4), np.nan)).astype(
            np.float32
        ),
        "phase_openings": (attempt.phase_opening if attempt else np.full(3, np.nan)).astype(np.float32),
    }
    return {"attrs": attempt_attrs, "datasets": datasets}


def shard_attrs(manifest: dict[str, Any]) -> dict[str, Any]:
    return {"attempt_reasons": json.dumps(list(ATTEMPT_REASONS))}


def record_extra(manifest: dict[str, Any], items: list[WorkItem]) -> dict[str, Any]:
    """The scorer's identity, at the top of the evaluation's record."""
    return {"scorer": manifest["evaluate"]["scorer"]}


STAGE = Stage(
    name="evaluate",
    directory="evaluation",
    schema="datagen.evaluation",
    schema_version=2,
    group="attempts",
    inputs=("objects",),
    keyed_inputs=False,
    plan=plan,
    process=process,
    shard_attrs=shard_attrs,
    record_extra=record_extra,
)
