"""`datagen.pipeline.heap`: a process that keeps freed memory faults its blocks in once, not once per use."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

# In a fresh process: 20 rounds of four 12 MB NumPy blocks made and freed together (the way an
# item's temporaries come and go); print the minor page faults of the last 19 rounds. glibc
# returns the 48 MB to the kernel after each round (more than twice its largest block is free at
# the heap's top), so each round faults them in again: at least 24 faults (2 MB pages), 11,700
# with 4 kB ones.
_PROBE = """
import json, resource
import numpy as np
from datagen.pipeline.heap import keep_freed_memory
kept = keep_freed_memory()
faults = []
for _ in range(20):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    blocks = [np.ones(3_000_000, np.float32) for _ in range(4)]
    del blocks
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(json.dumps({"kept": kept, "faults": sum(faults[1:])}))
"""


def _probe(keep: bool) -> dict:
    env = {**os.environ, "DATAGEN_KEEP_FREED_MEMORY": "1" if keep else "0"}
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc")
def test_a_block_freed_is_reused_without_faulting_it_in_again():
    plain, kept = _probe(False), _probe(True)
    assert not plain["kept"] and kept["kept"]
    assert plain["faults"] >= 19 * 24  # given back and faulted in again, round after round
    assert kept["faults"] < 100  # faulted in once, in the first round, then reused
