"""Shared fixtures: small manifests on built-in primitives that run in seconds."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from datagen.manifest import load_manifest

# Worker processes and subprocesses of the tests use one thread each: the suite runs on 2 cores.
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

REPO = Path(__file__).resolve().parent.parent
DATAGEN = [sys.executable, "-m", "datagen.cli.main"]

SMALL = """
[dataset]
name = "small"
seed = 11
stages = {stages}

[objects]
shard_size = 3
max_edge = 0.008

[[objects.sets]]
name = "prims"
builtin = "primitives"
families = ["cube", "box", "sphere"]
limit = {limit}

[analyze]
shard_size = 2
num_approaches = 16
"""


def write_manifest(directory: Path, *, stages: str = '["objects"]', limit: int = 9, extra: str = "") -> Path:
    path = directory / "manifest.toml"
    path.write_text(SMALL.format(stages=stages, limit=limit) + extra)
    return path


@pytest.fixture
def small_manifest(tmp_path: Path) -> tuple[Path, dict]:
    path = write_manifest(tmp_path)
    return path, load_manifest(path)


def contents(record_dir: Path) -> dict[str, object]:
    """What must be equal between two runs: shard content hashes and failed items."""
    from datagen.record import Record

    record = Record.load(record_dir)
    return {
        "shards": {s["path"]: (s["content_hash"], tuple(s["items"])) for s in record.shards},
        "failed": sorted((f["stage"], f["key"]) for f in record.failed),
    }


@pytest.fixture(scope="session")
def quickstart(tmp_path_factory) -> tuple[Path, dict, object]:
    """The shipped quickstart manifest, run once per test session: (directory, manifest, record)."""
    from datagen.runner import run

    out = tmp_path_factory.mktemp("quickstart") / "data"
    manifest = load_manifest(REPO / "manifests" / "quickstart.toml")
    record = run(manifest, out, jobs=2, progress=False)
    return out, manifest, record
