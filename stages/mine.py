"""mine stage (paper §4 negatives, docs/design.md §6.5): self-contained training samples per snapshot.

One item per (scene, snapshot), from the pairs visible in that snapshot: positives (pattern 0);
pattern 1, pairs that failed in physics; pattern 2, pairs valid in physics whose every approach
collides in the scene or is not executable; pattern 3, positives whose second contacts are
permuted within the same object, kept when the new grasp vector is more than `rematch_angle_deg`
from the original and the new width fits the gripper.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from datagen.errors import SkippedItem
from datagen.gripper import load_gripper
from datagen.scene_labels import VALID
from datagen.shards import Item
from datagen.splits import SPLITS, assign_splits
from datagen.stage import ItemContext, Stage, WorkItem

POSITIVE, PHYSICS_NEGATIVE, SCENE_NEGATIVE, REMATCHED_NEGATIVE = 0, 1, 2, 3


def pair_patterns(label: np.ndarray, physics: np.ndarray) -> np.ndarray:
    """[N] uint8 pattern of each scene pair (scenes shard `label`, `physics`): POSITIVE where
    labelled, else PHYSICS_NEGATIVE where not physics-valid, else SCENE_NEGATIVE (valid in
    physics, but no approach is free in the scene and executable)."""
    return np.where(label, POSITIVE, np.where(physics != VALID, PHYSICS_NEGATIVE, SCENE_NEGATIVE)).astype(
        np.uint8
    )


def plan(manifest: dict[str, Any], upstream: dict[str, list[str]]) -> list[WorkItem]:
    """Item '<scene id>.s<k>' for snapshot k of every scene, with its split (`assign_splits` of all)."""
    snapshots = len(manifest["scenes"]["snapshot_frames"])
    assigned = assign_splits(upstream["scenes"], manifest["mine"]["split"], manifest["dataset"]["seed"])
    split_of = {scene: name for name, scenes in assigned.items() for scene in scenes}
    return [
        WorkItem(key=f"{scene}.s{k}", payload={"scene": scene, "snapshot": k, "split": split_of[scene]})
        for scene in upstream["scenes"]
        for k in range(snapshots)
    ]


def reads(work: WorkItem, available: dict[str, list[str]], manifest: dict[str, Any]) -> dict[str, list[str]]:
    """A sample reads its scene alone."""
    return {"scenes": [work.payload["scene"]]}


def splits(manifest: dict[str, Any], items: list[WorkItem]) -> dict[str, Any]:
    """The record's `splits`: scene ids per split."""
    out: dict[str, set[str]] = {name: set() for name in SPLITS}
    for w in items:
        out[w.payload["split"]].add(w.payload["scene"])
    return {"splits": {name: sorted(scenes) for name, scenes in out.items()}}


def rematch(
    p1: np.ndarray,
    p2: np.ndarray,
    group: np.ndarray,
    rng: np.random.Generator,
    min_angle: float,
    max_width: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Pattern-3 candidates (indices i, j): pair (p1[i], p2[j]) with j a permutation of i within each group.

    Kept when the new grasp vector is more than `min_angle` (rad) from pair i's and 0 < width ≤ max_width.
    """
    first, second = [], []
    for g in np.unique(group):
        members = np.flatnonzero(group == g)
        if len(members) < 2:
            continue
        first.append(members)
        second.append(rng.permutation(members))
    if not first:
        return np.zeros(0, int), np.zeros(0, int)
    i, j = np.concatenate(first), np.concatenate(second)
    old = p2[i] - p1[i]
    new = p2[j] - p1[i]
    width = np.linalg.norm(new, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.einsum("ij,ij->i", old, new) / (np.linalg.norm(old, axis=1) * width)
    keep = (width > 0) & (width <= max_width) & (np.arccos(np.clip(cos, -1, 1)) > min_angle)
    return i[keep], j[keep]


def _take(indices: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    if len(indices) <= count:
        return indices
    return np.sort(rng.choice(indices, count, replace=False))


def process(work: WorkItem, ctx: ItemContext) -> Item:
    p = ctx.params
    rng = ctx.rng
    scene_id, k = work.payload["scene"], work.payload["snapshot"]
    scene = ctx.inputs.get("scenes", scene_id)
    ds, attrs = scene["datasets"], scene["attrs"]
    visible = ds["visible"][:, k]
    label, physics = ds["label"], ds["physics"]
    pair_pattern = pair_patterns(label, physics)
    positives = _take(np.flatnonzero(visible & (pair_pattern == POSITIVE)), p["max_positives"], rng)
    pools = {
        pattern: np.flatnonzero(visible & (pair_pattern == pattern))
        for pattern in (PHYSICS_NEGATIVE, SCENE_NEGATIVE)
    }
    max_width = load_gripper(ctx.manifest["analyze"]["gripper"]).max_opening
    i, j = rematch(
        ds["p1"][positives],
        ds["p2"][positives],
        ds["pair_object"][positives],
        rng,
        np.radians(p["rematch_angle_deg"]),
        max_width,
    )
    chosen_p1, chosen_p2, patterns = (
        [ds["p1"][positives]],
        [ds["p2"][positives]],
        [np.zeros(len(positives), np.uint8)],
    )
    for pattern, ratio in zip(
        (PHYSICS_NEGATIVE, SCENE_NEGATIVE, REMATCHED_NEGATIVE), p["pattern_ratios"], strict=True
    ):
        # At least one negative of each pattern with a positive ratio, where the snapshot has one.
        want = max(1, round(ratio * len(positives))) if ratio > 0 else 0
        if pattern == REMATCHED_NEGATIVE:
            picked = _take(np.arange(len(i)), want, rng)
            a, b = ds["p1"][positives][i[picked]], ds["p2"][positives][j[picked]]
        else:
            picked = _take(pools[pattern], want, rng)
            a, b = ds["p1"][picked], ds["p2"][picked]
        chosen_p1.append(a)
        chosen_p2.append(b)
        patterns.append(np.full(len(a), pattern, np.uint8))
    pattern = np.concatenate(patterns)
    n_pos, n_neg = int((pattern == POSITIVE).sum()), int((pattern != POSITIVE).sum())
    if n_pos < p["min_positives"] or n_neg < p["min_negatives"]:
        raise SkippedItem(
            f"too few visible pairs: {n_pos} positives, {n_neg} negatives "
            f"(need {p['min_positives']} and {p['min_negatives']})"
        )
    p1, p2 = np.concatenate(chosen_p1), np.concatenate(chosen_p2)
    origin = np.asarray(attrs["volume_origin"], dtype=np.float64)
    voxel = float(attrs["voxel_size"])
    return {
        "datasets": {
            "tsdf": ds["tsdf"][k],
            # Which voxels any fused frame updated (weight > 0), 8 along z per byte: the trainer's
            # input transform tells unobserved voxels (tsdf 1) from observed free space (also 1).
            "observed": np.packbits(ds["weight"][k] > 0, axis=-1),
            "p1": p1.astype(np.float32),
            "p2": p2.astype(np.float32),
            # Continuous voxel coordinates: voxel (i, j, k) has its centre at integer (i, j, k).
            "p1_voxel": ((p1 - origin) / voxel - 0.5).astype(np.float32),
            "p2_voxel": ((p2 - origin) / voxel - 0.5).astype(np.float32),
            "label": pattern == POSITIVE,
            "pattern": pattern,
        },
        "attrs": {
            "scene_id": scene_id,
            "snapshot": k,
            "snapshot_frames": int(ds["snapshot_frames"][k]),
            "num_objects": int(len(ds["object_ids"])),
            "split": work.payload["split"],
            "volume_origin": origin.tolist(),
            "voxel_size": voxel,
        },
    }


STAGE = Stage(
    name="mine",
    directory="samples",
    schema="datagen.samples",
    schema_version=2,
    group="samples",
    inputs=("scenes",),
    keyed_inputs=False,
    compression=lambda manifest: manifest["mine"]["compression"],
    plan=plan,
    process=process,
    reads=reads,
    record_extra=splits,
)
