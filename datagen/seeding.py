"""Per-item random generators (docs/design.md §3): never the global RNG.

Each work item draws from SeedSequence(dataset seed, stage name, item key), so its draws do not
depend on the worker count, the order work runs in, or how often the run was interrupted.
"""

from __future__ import annotations

import hashlib
import heapq

import numpy as np


def item_seed_sequence(seed: int, stage: str, key: str) -> np.random.SeedSequence:
    digest = hashlib.sha256(f"{stage}\0{key}".encode()).digest()
    words = np.frombuffer(digest, dtype="<u4").tolist()
    return np.random.SeedSequence(entropy=[int(seed), *words])


def item_rng(seed: int, stage: str, key: str) -> np.random.Generator:
    """The generator of work item (stage, key) in a dataset with `seed`."""
    return np.random.default_rng(item_seed_sequence(seed, stage, key))


def draw_subset(seed: int, stage: str, key: str, pool: list[str], n: int) -> list[str]:
    """`n` members of `pool` drawn uniformly without replacement for item (stage, key), in draw order.

    Each member gets the priority sha256(seed, stage, key, member) and the n lowest are drawn,
    lowest first: a uniform draw, and a stable one. Adding a member to the pool changes the
    draw only of the items where it lands among the n lowest; removing one, only of the items
    that drew it. So when an object set grows, only the scenes that draw the new object change.
    """
    prefix = f"{int(seed)}\0{stage}\0{key}\0".encode()
    return heapq.nsmallest(max(0, n), pool, key=lambda m: (hashlib.sha256(prefix + m.encode()).digest(), m))
