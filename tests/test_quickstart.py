"""The shipped quickstart manifest end to end: every stage, verify, and the mining rules on its data."""

from __future__ import annotations

import numpy as np
from datagen.stages.mine import PHYSICS_NEGATIVE, POSITIVE, SCENE_NEGATIVE

from datagen.record import Record
from datagen.scene_labels import VALID
from datagen.stats import dataset_stats, iter_items
from datagen.verify import verify_dataset


def test_quickstart_runs_every_stage_and_verifies(quickstart):
    out, manifest, record = quickstart
    assert record.failed == []
    assert {s["stage"] for s in record.shards} == set(manifest["dataset"]["stages"])
    assert verify_dataset(out)[1] == []
    text = dataset_stats(out)
    for section in ("objects:", "analyze:", "validate:", "scenes:", "mine:"):
        assert section in text


def test_patterns_follow_the_ratios_on_quickstart_data(quickstart):
    out, manifest, _ = quickstart
    record = Record.load(out)
    ratios = manifest["mine"]["pattern_ratios"]
    scenes = dict(iter_items(record, "scenes"))
    samples = list(iter_items(record, "mine"))
    assert samples
    for _, item in samples:
        scene = scenes[item["attrs"]["scene_id"]]["datasets"]
        visible = scene["visible"][:, item["attrs"]["snapshot"]]
        pools = {
            PHYSICS_NEGATIVE: (visible & (scene["physics"] != VALID)).sum(),
            SCENE_NEGATIVE: (visible & (scene["physics"] == VALID) & ~scene["label"]).sum(),
        }
        counts = np.bincount(item["datasets"]["pattern"], minlength=4)
        n_pos = counts[POSITIVE]
        assert n_pos == min((visible & scene["label"]).sum(), manifest["mine"]["max_positives"])
        for pattern, ratio in zip((PHYSICS_NEGATIVE, SCENE_NEGATIVE), ratios, strict=False):
            assert counts[pattern] == min(round(ratio * n_pos), pools[pattern])
        assert counts[3] <= round(ratios[2] * n_pos)


def test_no_scene_in_two_splits(quickstart):
    out, _, _ = quickstart
    record = Record.load(out)
    splits = record.extra["splits"]
    seen = [s for ids in splits.values() for s in ids]
    assert len(seen) == len(set(seen))  # each scene in exactly one split
    assert set(seen) == {key for key, _ in iter_items(record, "scenes")}
    for _, item in iter_items(record, "mine"):
        assert item["attrs"]["scene_id"] in splits[item["attrs"]["split"]]
