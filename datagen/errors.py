"""Exceptions shared by every stage, and the one-line messages of system failures.

`ItemError` marks one work item as failed (a broken mesh, a diverged trial): the runner records
its message as the item's reason and goes on. Anything else raised by a stage is a bug and is
recorded the same way, with its type name in front. The other `DatagenError`s stop a command:
the `datagen` command prints their message on one line and exits 2.
"""

from __future__ import annotations

import errno
import os
import re
import sys
from pathlib import Path


class DatagenError(Exception):
    """Base class of datagen's own errors."""


class ItemError(DatagenError):
    """One work item cannot be produced; the message says why (and names the file if any)."""


class SkippedItem(DatagenError):
    """A work item deliberately produces nothing (e.g. a snapshot with too few samples); not a failure.

    The runner lists it under its shard's `skipped` with the message as the reason.
    """


class InputFailed(SkippedItem):
    """A work item's input item was not produced (it failed or was skipped upstream).

    Listed as skipped ("input failed: ..."), so one broken object counts as one failure.
    """


class ManifestError(DatagenError):
    """A manifest is invalid; the message names the file, the key and what was expected."""


class UsageError(DatagenError):
    """A command-line option is invalid (e.g. `--jobs 0`); checked before anything is created."""


class ShardError(DatagenError):
    """A shard cannot be read: wrong schema, wrong version, truncated or corrupt file."""


class DatasetLocked(DatagenError):
    """Another process is writing the dataset directory; the message names it (host, pid, start)."""


class InputsChanged(DatagenError):
    """The inputs of a dataset differ from its record; the message lists what changed and the ways on."""


class StorageError(DatagenError):
    """The file system refused an operation (no space, read-only, permissions); names path and cause."""


_ADVICE = {
    errno.ENOSPC: "free some space or choose another --out, then rerun the same command: finished "
    "shards are kept",
    errno.EDQUOT: "free some space or choose another --out, then rerun the same command: finished "
    "shards are kept",
    errno.EROFS: "the file system is read-only: choose a writable --out",
    errno.EACCES: "choose a writable --out, or fix the permissions",
    errno.EPERM: "choose a writable --out, or fix the permissions",
    errno.ENOTDIR: "a part of the path is a file, not a folder: choose another --out",
    errno.EEXIST: "a file is in the way: choose another --out",
}
_H5_ERRNO = re.compile(r"errno = (\d+)")


def storage_error(exc: OSError, path: Path | str | None = None) -> StorageError:
    """A `StorageError` for `exc`: '<path>: <cause> (<ERRNO>); <what to do>'.

    h5py reports failed writes as OSError without errno but with 'errno = N' in the text; both
    forms are understood.
    """
    code = exc.errno
    if code is None:
        found = _H5_ERRNO.search(str(exc))
        code = int(found.group(1)) if found else None
    where = path if path is not None else exc.filename
    cause = os.strerror(code) if code is not None else str(exc)
    name = errno.errorcode.get(code, "") if code is not None else ""
    advice = _ADVICE.get(code, "check the path and the file system, then rerun the same command")
    return StorageError(f"{where}: {cause}{f' ({name})' if name else ''}; {advice}")


def warn(message: str) -> None:
    """A one-line warning on stderr (the command goes on)."""
    print(f"datagen: warning: {message}", file=sys.stderr, flush=True)
