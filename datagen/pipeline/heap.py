"""The C heap of a process that builds items: keep freed memory for reuse.

NumPy's large temporaries (a 640×480 float image is 1.2 MB) and Open3D's volumes are allocated
and freed over and over. glibc's malloc returns such blocks to the kernel when they are freed (it
maps them separately, or trims the heap's top), so the next one is faulted in again page by page:
on the development VM about 60,000 faults, 0.15-0.3 s of system time, for one scene's fusion
alone. `keep_freed_memory` makes the process keep them: the same computations, none of those
faults, and a resident size that stays at its peak instead of falling back between items.

`datagen.pipeline.runner.run_shard` calls it in whichever process runs a shard (the worker's,
or the caller's at ``--jobs 1``), and the benchmarks that time those items call it too. Set the
environment variable ``DATAGEN_KEEP_FREED_MEMORY=0`` to leave malloc as it is.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import os

__all__ = ["keep_freed_memory"]

# mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_MAX = -1, -2, -4
# No block is mapped on its own (glibc maps those of 128 kB - 32 MiB and up, and unmaps them when
# freed: a 128³ TSDF volume is 40 MB), so every block comes from the heap ...
_MMAP_MAX = 0
# ... whose free top is returned to the kernel only past 1 GiB: a worker keeps what its items
# need at once, and gives back what one exceptional item took beyond that
_TRIM_THRESHOLD = 1 << 30
_TOP_PAD = 64 << 20  # the heap grows in steps of this, not page by page


@functools.cache
def keep_freed_memory() -> bool:
    """Have this process's malloc keep freed memory for reuse (see the module docstring). Returns
    whether it was set: False off glibc or with ``DATAGEN_KEEP_FREED_MEMORY=0``. Once per process;
    it changes no computed value."""
    if os.environ.get("DATAGEN_KEEP_FREED_MEMORY", "1") == "0":
        return False
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
        libc.gnu_get_libc_version  # noqa: B018 - glibc only: musl and macOS lack both
    except (OSError, AttributeError, TypeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    return all(
        mallopt(param, value) == 1
        for param, value in (
            (_M_MMAP_MAX, _MMAP_MAX),
            (_M_TRIM_THRESHOLD, _TRIM_THRESHOLD),
            (_M_TOP_PAD, _TOP_PAD),
        )
    )
