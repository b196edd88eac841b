"""Atomic replacement of files: write a temporary, fsync, rename (the record; shards share the naming)."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

from datagen.errors import storage_error

TMP_SUFFIX = ".tmp"


def temporary_path(path: Path) -> Path:
    """Where `path` is written before its rename: `<name>.tmp-<pid>`, unique per writing process."""
    path = Path(path)
    return path.with_name(f"{path.name}{TMP_SUFFIX}-{os.getpid()}")


def write_text_atomic(path: Path, text: str) -> None:
    """Replace `path` by `text`; on a full or read-only disk the old file stays and StorageError says why."""
    tmp = temporary_path(path)
    try:
        with open(tmp, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise storage_error(exc, path) from None
