"""validate stage (paper §4 "Label validation", docs/design.md §6.3): MuJoCo grasp trials per object.

Which (pair, approach) to try is a policy of the manifest: every analytic positive (or a uniform
draw of `max_positives` of them) at up to K free approaches spread evenly around g, plus a
`negative_fraction` draw of the analytic negatives that have a free approach, so the analytic
label's precision and recall can be measured against physics. Each trial stores both verdicts
(`in_hand`, `at_contacts`) and its outcome code; `success` is the one `success_rule` names
(schemas/validated.v2.json).
"""

from __future__ import annotations

import json
from dataclasses import asdict
from functools import cache
from typing import Any

import numpy as np

from datagen.approach import approach_vector
from datagen.gripper import load_gripper
from datagen.physics import HandSpec, PhysicsProfile, hand_spec
from datagen.shards import Item
from datagen.stage import ItemContext, Stage, WorkItem
from datagen.trials import TrialProtocol, run_trials

_METRICS = ("closing_linear", "closing_angular", "shaking_linear", "shaking_angular")


def physics_profile(params: dict[str, Any]) -> PhysicsProfile:
    physics = dict(params["physics"])
    physics["contact_timeconst"] = physics["contact_timeconst"] or None  # 0 in a manifest = 2 · timestep
    return PhysicsProfile.from_dict(physics)


def trial_protocol(params: dict[str, Any]) -> TrialProtocol:
    protocol = dict(params["protocol"])
    protocol["load_axes"] = tuple(protocol["load_axes"])
    return TrialProtocol(**protocol, success_rule=params["success_rule"])


def spread(indices: np.ndarray, k: int) -> np.ndarray:
    """Up to k of the sorted `indices`, evenly spaced along them (all of them if there are ≤ k)."""
    if len(indices) <= k:
        return indices
    return indices[(np.arange(k) * len(indices)) // k]


def select_trials(
    label: np.ndarray, free: np.ndarray, rng: np.random.Generator, params: dict[str, Any]
) -> tuple[np.ndarray, np.ndarray]:
    """(pair [M], approach [M]) to try, in pair order: the manifest's selection policy."""
    positives = np.flatnonzero(label)
    if params["max_positives"] and len(positives) > params["max_positives"]:
        positives = np.sort(rng.choice(positives, params["max_positives"], replace=False))
    negatives = np.flatnonzero(~label & free.any(axis=1))
    n_negatives = int(round(params["negative_fraction"] * len(negatives)))
    negatives = np.sort(rng.choice(negatives, n_negatives, replace=False)) if n_negatives else negatives[:0]
    pairs, approaches = [], []
    for group, k in (
        (positives, params["approaches_per_positive"]),
        (negatives, params["approaches_per_negative"]),
    ):
        for j in group:
            chosen = spread(np.flatnonzero(free[j]), k)
            pairs.append(np.full(len(chosen), j))
            approaches.append(chosen)
    if not pairs:
        return np.zeros(0, np.int32), np.zeros(0, np.int16)
    pair, approach = np.concatenate(pairs), np.concatenate(approaches)
    order = np.lexsort((approach, pair))
    return pair[order].astype(np.int32), approach[order].astype(np.int16)


def plan(manifest: dict[str, Any], upstream: dict[str, list[str]]) -> list[WorkItem]:
    """One item per analysed object, same keys."""
    return [WorkItem(key=key) for key in upstream["analyze"]]


def process(work: WorkItem, ctx: ItemContext) -> Item:
    obj = ctx.inputs.get("objects", work.key)
    grasps = ctx.inputs.get("analyze", work.key)["datasets"]
    pair, approach = select_trials(grasps["label"], grasps["free"], ctx.rng, ctx.params)
    p1 = grasps["p1"][pair].astype(np.float64)
    p2 = grasps["p2"][pair].astype(np.float64)
    num_approaches = grasps["free"].shape[1]
    a = approach_vector(p2 - p1, grasps["approach0"][pair], approach, num_approaches) if len(pair) else p1
    result = run_trials(
        obj,
        (p1, p2, a),
        physics_profile(ctx.params),
        trial_protocol(ctx.params),
        hand=_hand(ctx.manifest),
        progress=ctx.progress,
    )
    datasets = {
        "pair": pair,
        "approach": approach,
        "analytic_label": grasps["label"][pair],
        "success": result["success"],
        "in_hand": result["in_hand"],
        "at_contacts": result["at_contacts"],
        "reason": result["reason"],
        "pregrasp_collision": result["pregrasp_collision"],
        "diverged": result["diverged"],
        **{name: result[name].astype(np.float32) for name in _METRICS},
    }
    return {
        "datasets": datasets,
        "attrs": {
            "num_trials": len(pair),
            **{f"num_{name}": int(result[name].sum()) for name in ("success", "in_hand", "at_contacts")},
        },
    }


def _hand(manifest: dict[str, Any]) -> HandSpec:
    """The hand of the gripper the analysis used: one gripper definition serves every stage."""
    return _hand_of(manifest["analyze"]["gripper"])


@cache
def _hand_of(gripper: str) -> HandSpec:
    return hand_spec(load_gripper(gripper))  # hulls and pad fit: build once per process


def shard_attrs(manifest: dict[str, Any]) -> dict[str, Any]:
    params = manifest["validate"]
    return {
        "physics_profile": physics_profile(params).to_json(),
        "trial_protocol": json.dumps(trial_protocol(params).as_dict(), sort_keys=True),
        "hand": json.dumps(asdict(_hand(manifest)), sort_keys=True),
    }


STAGE = Stage(
    name="validate",
    directory="validated",
    schema="datagen.validated",
    schema_version=2,
    group="objects",
    inputs=("objects", "analyze"),
    plan=plan,
    process=process,
    shard_attrs=shard_attrs,
)
