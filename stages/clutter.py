"""clutter stage (paper §5.3, Table 2 layout): clutter-removal rounds of an evaluation.

One item per round, key '<set>.n<clutter, 2 digits>.r<round, 5 digits>': draw the cell's objects
and drop them into the tray (the evaluate stage's draw, `cell_objects`, and the scenes stage's
drop, `drop_scene`), then run the round (`datagen.evaluation.removal.clutter_round`): settle in
MuJoCo, render the noisy views of the current state (`observe_scene`, poses from MuJoCo), fuse,
detect, execute, remove, until the tray is empty, no grasp is found, the failure rule ends it or
the attempts run out. Every attempt is one row of the item's ``attempts/`` group.

Why one item per round and not one per attempt: the job runner tracks items by the content of
what they read, and a stage's items read only earlier stages, each shard on whatever worker is
free; attempt k needs the scene that attempts < k left, which exists only once they ran. A chain
of items would need the runner to order items within a stage. So a round is the unit of work (and
of resume: a killed evaluation redoes at most the rounds in flight, `clutter_removal.shard_size`
1 by default), and each attempt within it depends only on what its row stores: the poses it
started from (a fresh MuJoCo model of the objects still there, at rest) and its own generators,
SeedSequence(seed, 'clutter', '<key>/<k>') for the views and the noise and
SeedSequence(seed, 'clutter.scorer', '<key>/<k>') for a random scorer. Nothing depends on the
worker count or on the other rounds.

Settings: the round's own are the [clutter_removal] table (`manifest["clutter"]`); cells, scene,
detection, metrics, execution and the scorer are the evaluation's (`manifest["evaluate"]`).
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from datagen.evaluation.cells import cell_objects, cells, scene_params
from datagen.evaluation.detect import Detection, DetectParams, detect_grasp
from datagen.evaluation.execute import ATTEMPT_REASONS, ExecuteSetup
from datagen.evaluation.metrics import MetricParams
from datagen.evaluation.removal import END_REASONS, FATES, RoundRules, clutter_round
from datagen.evaluation.scorers import make_scorer
from datagen.physics.bodies import ObjectSpec
from datagen.pipeline.shards import Item
from datagen.pipeline.stage import ItemContext, Stage, WorkItem
from datagen.scenes.construct import drop_scene, observe_scene
from datagen.seeding import item_rng
from datagen.timing import timed

DOMAIN = "clutter"
SCORER_DOMAIN = "clutter.scorer"


def round_key(object_set: str, clutter: int, index: int) -> str:
    """Item key of round `index` of the cell (object set, clutter level)."""
    return f"{object_set}.n{clutter:02d}.r{index:05d}"


def plan(manifest: dict[str, Any], upstream: dict[str, list[str]]) -> list[WorkItem]:
    """Rounds by object set, clutter level and round index, in the manifest's order."""
    return [
        WorkItem(round_key(name, level, i), {"set": name, "clutter": level, "round": i})
        for name, level in cells(manifest, upstream)
        for i in range(manifest[DOMAIN]["rounds_per_cell"])
    ]


def process(work: WorkItem, ctx: ItemContext) -> Item:
    p, own = ctx.manifest["evaluate"], ctx.params
    seed = ctx.manifest["dataset"]["seed"]
    objects, object_of = cell_objects(work.payload["set"], work.payload["clutter"], ctx, p["repeat_objects"])
    timings: dict[str, float] = {}
    view = scene_params(p["scene"])
    dropped = drop_scene(objects, ctx.rng, view, timings)
    kept = [object_of[k] for k in dropped["keys"]]
    setup = ExecuteSetup.from_manifest(p["execute"], p["gripper"])
    specs = [ObjectSpec.from_item(ctx.inputs.get("objects", key), name=key) for key in kept]
    origin, voxel = p["scene"]["volume_origin"], p["scene"]["voxel_size"]
    params = DetectParams(**p["detect"])
    fov: list[float] = []
    extrinsics: list[np.ndarray] = []

    def observe(k: int, there: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        surfaces = [dropped["surfaces"][i] for i in there]
        seen = observe_scene(surfaces, poses, item_rng(seed, DOMAIN, f"{work.key}/{k}"), view, timings)
        fov.append(seen["fov"])
        extrinsics.append(seen["extrinsics"])
        return seen["tsdf"][0], seen["weight"][0]

    def detect(k: int, tsdf: np.ndarray, weight: np.ndarray) -> Detection:
        scorer = make_scorer(p["scorer"], item_rng(seed, SCORER_DOMAIN, f"{work.key}/{k}"))
        with timed(timings, "detect"):
            return detect_grasp(tsdf, weight, origin, voxel, scorer, setup.gripper, params)

    rules = RoundRules(own["max_attempts"], own["max_failures"], own["failure_rule"])
    result = clutter_round(
        specs,
        kept,
        dropped["surfaces"],
        dropped["poses"],
        observe,
        detect,
        setup,
        rules,
        MetricParams(**p["metrics"]),
        timings,
    )
    attempts = result["attempts"]
    done = len(attempts["success"])
    fate = result["fate"]
    counts = {name: int((fate == i).sum()) for i, name in enumerate(FATES)}
    num = len(kept)
    datasets = {
        "object_ids": np.array(kept, dtype="S"),
        "object_poses": dropped["poses"],
        "resettle_drift": result["resettle_drift"],
        "resettle_turn": result["resettle_turn"],
        "object_fate": np.array([FATES[i] for i in fate], dtype="S"),
        "object_removed_at": result["removed_at"],
        "attempts/extrinsics": np.array(extrinsics[:done]).reshape(done, view.num_views, 4, 4),
        "attempts/fov_deg": np.array(fov[:done], np.float64),
        **{f"attempts/{name}": values for name, values in attempts.items()},
    }
    attrs = {
        "object_set": work.payload["set"],
        "clutter": work.payload["clutter"],
        "round": work.payload["round"],
        "objects": num,
        "attempts": done,
        "successes": int(attempts["success"].sum()),
        "removed_by_grasp": counts["grasped"],
        "removed_by_hand": counts["by_hand"],
        "left_tray": counts["left_tray"],
        "remaining": counts["remaining"],
        "gcr": counts["grasped"] / num if num else float("nan"),
        "gsr": float(attempts["success"].mean()) if done else float("nan"),
        "end_reason": result["end"],
        "max_attempts": result["cap"],
        "removed_objects": json.dumps([object_of[k] for k in dropped["removed"]]),
        "settle_time": dropped["settle_time"],
        "resettle_time": result["resettle_time"],
        "resettle_drift_max": float(np.nanmax(result["resettle_drift"])) if num else float("nan"),
        "views_fused": view.snapshot_frames[0],
        "timings": json.dumps({k: round(v, 6) for k, v in sorted(timings.items())}),
    }
    return {"datasets": datasets, "attrs": attrs}


def shard_attrs(manifest: dict[str, Any]) -> dict[str, Any]:
    return {
        "attempt_reasons": json.dumps(list(ATTEMPT_REASONS)),
        "end_reasons": json.dumps(list(END_REASONS)),
        "fates": json.dumps(list(FATES)),
        "evaluate_params": json.dumps(manifest["evaluate"], sort_keys=True),
    }


STAGE = Stage(
    name=DOMAIN,
    directory="clutter",
    schema="datagen.clutter",
    schema_version=2,
    group="rounds",
    inputs=("objects",),
    keyed_inputs=False,
    plan=plan,
    process=process,
    shard_attrs=shard_attrs,
)
