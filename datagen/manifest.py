"""Manifests: load a TOML file, validate it against `schemas/manifest.v1.json`, fill defaults, hash it."""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

from datagen.errors import ManifestError
from datagen.schemas import resolve_layout

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


def load_manifest(path: str | Path, *, layout: str = "manifest") -> dict[str, Any]:
    """Parse and validate the manifest at `path`; every default resolved, folder paths absolute.

    `layout`: the manifest kind (`schemas/<layout>.v1.json`), a dataset manifest by default.
    Raises ManifestError (naming the file, the key and what was expected) before any work starts.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError as exc:
        raise ManifestError(f"{path}: manifest not found") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ManifestError(f"{path}: not valid TOML ({exc})") from exc
    return resolve_layout(data, layout, 1, source=str(path), base_dir=path.resolve().parent)


def manifest_hash(manifest: dict[str, Any]) -> str:
    """sha256 of the resolved manifest's canonical JSON (sorted keys, no whitespace)."""
    return hashlib.sha256(canonical_json(manifest).encode()).hexdigest()


def canonical_json(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"))
