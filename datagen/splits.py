"""Train / validation / test splits by scene, never by sample: every sample of a scene shares its split."""

from __future__ import annotations

import hashlib

SPLITS = ("train", "val", "test")


def scene_split(scene_id: str, fractions: list[float], seed: int) -> str:
    """The split of `scene_id`: a uniform draw from sha256(seed, scene id) against the cumulative fractions.

    Deterministic and independent of every other scene, so adding scenes never moves old ones.
    """
    digest = hashlib.sha256(f"{seed}\0{scene_id}".encode()).digest()
    u = int.from_bytes(digest[:8], "little") / 2**64
    total = sum(fractions)
    edge = 0.0
    for name, fraction in zip(SPLITS, fractions, strict=True):
        edge += fraction / total
        if u < edge:
            return name
    return SPLITS[len(fractions) - 1]
