"""Exceptions shared by every stage.

`ItemError` marks one work item as failed (a broken mesh, a diverged trial): the runner records
its message as the item's reason and goes on. Anything else raised by a stage is a bug and is
recorded the same way, with its type name in front.
"""


class DatagenError(Exception):
    """Base class of datagen's own errors."""


class ItemError(DatagenError):
    """One work item cannot be produced; the message says why (and names the file if any)."""


class SkippedItem(DatagenError):
    """A work item deliberately produces nothing (e.g. a snapshot with too few samples); not a failure.

    The runner lists it under its shard's `skipped` with the message as the reason.
    """


class ManifestError(DatagenError):
    """A manifest is invalid; the message names the file, the key and what was expected."""


class ShardError(DatagenError):
    """A shard cannot be read: wrong schema, wrong version, truncated or corrupt file."""
