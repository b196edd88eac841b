"""Manifests: load a TOML file, validate it against `schemas/manifest.v1.json`, fill defaults, hash it."""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

from datagen.errors import ManifestError
from datagen.schemas import resolve_config

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


def load_manifest(path: str | Path) -> dict[str, Any]:
    """Parse and validate the manifest at `path`; every default resolved, folder paths absolute.

    Raises ManifestError (naming the file, the key and what was expected) before any work starts.
    """
    return load_config(path, "manifest", 1)


def load_config(path: str | Path, layout: str, version: int) -> dict[str, Any]:
    """Parse the TOML file at `path` and validate it against `schemas/<layout>.v<version>.json`."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError as exc:
        raise ManifestError(f"{path}: {layout} not found") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ManifestError(f"{path}: not valid TOML ({exc})") from exc
    return resolve_config(data, layout, version, source=str(path), base_dir=path.resolve().parent)


def manifest_hash(manifest: dict[str, Any]) -> str:
    """sha256 of the resolved manifest's canonical JSON (sorted keys, no whitespace)."""
    return hashlib.sha256(canonical_json(manifest).encode()).hexdigest()


def canonical_json(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"))
