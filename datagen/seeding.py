"""Per-item random generators (DESIGN.md §3): never the global RNG.

Each work item draws from SeedSequence(dataset seed, stage name, item key), so its draws do not
depend on the worker count, the order work runs in, or how often the run was interrupted.
"""

from __future__ import annotations

import hashlib

import numpy as np


def item_seed_sequence(seed: int, stage: str, key: str) -> np.random.SeedSequence:
    digest = hashlib.sha256(f"{stage}\0{key}".encode()).digest()
    words = np.frombuffer(digest, dtype="<u4").tolist()
    return np.random.SeedSequence(entropy=[int(seed), *words])


def item_rng(seed: int, stage: str, key: str) -> np.random.Generator:
    """The generator of work item (stage, key) in a dataset with `seed`."""
    return np.random.default_rng(item_seed_sequence(seed, stage, key))
