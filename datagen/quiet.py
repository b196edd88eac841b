"""Quieting C extensions, which print on the process's file descriptors, not on `sys.stdout`.

PyBullet prints a "pybullet build time" banner on stderr when it is imported, once per process;
V-HACD prints its progress on stdout. Python-level redirection cannot catch either.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType


@contextlib.contextmanager
def redirect_fd(fd: int, path: str | Path = os.devnull) -> Iterator[None]:
    """Send what is written on file descriptor `fd` (1 = stdout, 2 = stderr) to `path` meanwhile."""
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    saved = os.dup(fd)
    try:
        with open(path, "wb") as target:
            os.dup2(target.fileno(), fd)
            try:
                yield
            finally:
                os.dup2(saved, fd)
    finally:
        os.close(saved)


def import_pybullet() -> ModuleType:
    """The `pybullet` module, imported without its build-time banner."""
    if "pybullet" not in sys.modules:
        with redirect_fd(2):
            import pybullet  # noqa: F401
    return sys.modules["pybullet"]
