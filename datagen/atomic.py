"""Atomic replacement of files: write a temporary, fsync, rename (the record; shards share the naming)."""

from __future__ import annotations

import os
from pathlib import Path

TMP_SUFFIX = ".tmp"


def temporary_path(path: Path) -> Path:
    """Where `path` is written before its rename: `<name>.tmp-<pid>`, unique per writing process."""
    path = Path(path)
    return path.with_name(f"{path.name}{TMP_SUFFIX}-{os.getpid()}")


def write_text_atomic(path: Path, text: str) -> None:
    tmp = temporary_path(path)
    with open(tmp, "w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
