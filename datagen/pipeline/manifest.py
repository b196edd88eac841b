"""Manifests: load a TOML file, validate it against `schemas/manifest.v1.json`, fill defaults, hash it."""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

from datagen.errors import ManifestError
from datagen.schemas import hashed_view, resolve_layout

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


def load_manifest(path: str | Path, *, layout: str = "manifest") -> dict[str, Any]:
    """Parse and validate the manifest at `path`; every default resolved, folder paths absolute.

    `layout`: the manifest kind (`schemas/<layout>.v1.json`), a dataset manifest by default.
    Raises ManifestError (naming the file, the key and what was expected) before any work starts.
    """
    manifest = load_config(path, layout, 1)
    if layout == "manifest":
        check_manifest(manifest, str(path))
    return manifest


def load_config(path: str | Path, layout: str, version: int) -> dict[str, Any]:
    """Parse the TOML file at `path` and validate it against `schemas/<layout>.v<version>.json`."""
    path = Path(path)
    what, own_table, _ = _KINDS[layout]
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError as exc:
        raise ManifestError(f"{path}: no such file ({what} was expected)") from exc
    except IsADirectoryError as exc:
        raise ManifestError(f"{path}: a directory, not {what}") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ManifestError(f"{path}: not valid TOML ({exc})") from exc
    for other, (kind, table, command) in _KINDS.items():  # another command's file, told by its table
        if other != layout and table in data and own_table not in data:
            raise ManifestError(f"{path}: {kind} (its [{table}] table), not {what}: {command} takes it")
    return resolve_layout(data, layout, version, source=str(path), base_dir=path.resolve().parent)


# layout: (what it is, the table only it has, the command that reads it)
_KINDS = {
    "manifest": ("a dataset manifest", "dataset", "`datagen run`"),
    "eval-manifest": ("an evaluation manifest", "evaluation", "`datagen evaluate`"),
    "train": ("a training config", "train", "`datagen train --config`"),
}


def check_manifest(manifest: dict[str, Any], source: str) -> None:
    """What the schema cannot check (e.g. that the gripper file exists), by each stage's `check`.

    Raises ManifestError naming `source` (the manifest, or the record it came from) and the key.
    """
    from datagen.pipeline.registry import get_stage

    problems = []
    for name in manifest["dataset"]["stages"]:
        check = get_stage(name).check
        if check is not None:
            problems += check(manifest)
    if problems:
        more = f" (and {len(problems) - 1} more problem(s))" if len(problems) > 1 else ""
        raise ManifestError(f"{source}: {problems[0]}{more}")


def manifest_hash(manifest: dict[str, Any]) -> str:
    """sha256 of the resolved manifest's canonical JSON (sorted keys, no whitespace), keys the
    layout gained later left out at their default (`schemas.hashed_view`)."""
    return hashlib.sha256(canonical_json(hashed_view(manifest)).encode()).hexdigest()


def canonical_json(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"))
