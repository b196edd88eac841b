"""The dataset record `DIR/dataset.json`: resolved manifest, versions, plan, finished shards, failed items.

Only the coordinating process writes it (holding `DIR/.lock`), atomically, after every finished
shard, and only when something changed; a reader therefore always sees a consistent record.
Shard paths are relative to DIR.

Format 2 adds `plan` ({stage: {"shards": [[key, ...], ...] by shard index, "sources": {key:
[[path, sha256], ...]}}}: the shard assignment and the source files of each item) and, per
shard, `size` (bytes), `inputs_digest` (of its keys and their input digests) and `item_hashes`
({key: content hash} of the items it holds); see `datagen.pipeline.plan`.
"""

from __future__ import annotations

import json
import subprocess
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import datagen
from datagen.errors import ManifestError
from datagen.pipeline.atomic import write_text_atomic
from datagen.pipeline.manifest import manifest_hash
from datagen.schemas import at_unhashed_values, with_added_defaults

RECORD_NAME = "dataset.json"
FAILURE_LOG = "failures.log"  # DIR/failures.log: the tracebacks of items failed by an unexpected exception
RECORD_FORMAT = "datagen.record"
RECORD_VERSION = 2
_READABLE_VERSIONS = (1, 2)  # readers (status, stats, loaders) accept format 1; the runner needs 2
# Libraries whose versions can change a dataset's content.
_TRACKED = [
    "numpy",
    "h5py",
    "trimesh",
    "embreex",
    "python-fcl",
    "pybullet",
    "mujoco",
    "open3d",
    "scipy",
    "joblib",
]


def one_line(reason: str) -> str:
    """A failure or skip reason as `status`, `ls` and the run's summary show it: its first line,
    without the traceback that older records kept inline ("... [Traceback ...]")."""
    return reason.split("\n", 1)[0].split(" [Traceback", 1)[0].strip()


def package_versions() -> dict[str, str]:
    versions = {"datagen": datagen.__version__}
    for name in _TRACKED:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def code_version() -> str:
    """Git commit of the datagen checkout (with '-dirty' if modified), else the package version."""
    root = Path(datagen.__file__).resolve().parent.parent
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return f"datagen=={datagen.__version__}"
    return f"git:{commit}{'-dirty' if dirty else ''}"


@dataclass
class Record:
    """In-memory view of `DIR/dataset.json`."""

    directory: Path
    manifest: dict[str, Any]
    shards: list[dict[str, Any]] = field(default_factory=list)
    failed: list[dict[str, Any]] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)
    plan: dict[str, dict[str, Any]] = field(default_factory=dict)
    format_version: int = RECORD_VERSION

    @property
    def path(self) -> Path:
        return self.directory / RECORD_NAME

    @property
    def manifest_hash(self) -> str:
        return manifest_hash(self.manifest)

    def check_manifest(self, manifest: dict[str, Any]) -> None:
        """Refuse a record made from another manifest than `manifest`; where the two differ only
        in keys whose default changed content since the record was made, name them with the value
        that continues it as it was built."""
        if self.manifest_hash != manifest_hash(manifest):
            hint = ""
            for recorded, built in ((None, "before"), (self.manifest, "at another default of")):
                former, changed = at_unhashed_values(manifest, recorded=recorded)
                if changed and manifest_hash(former) == self.manifest_hash:
                    keys = ", ".join(f"{key} = {json.dumps(value)}" for key, value in changed.items())
                    hint = (
                        f"; it was built {built} {', '.join(changed)}: state {keys} in the manifest to "
                        "continue it as built, or"
                    )
                    break
            raise ManifestError(
                f"{self.path}: this directory holds a dataset of another manifest "
                f"(record {self.manifest_hash[:12]}, given {manifest_hash(manifest)[:12]}){hint or ';'} "
                "choose a new --out or delete the directory"
            )

    @classmethod
    def load(cls, directory: Path) -> Record:
        directory = Path(directory)
        path = directory / RECORD_NAME if directory.is_dir() else directory
        if not directory.exists():
            raise ManifestError(f"{directory}: no such {'file' if directory.suffix else 'directory'}")
        if path.suffix == ".toml":
            raise ManifestError(
                f"{path}: a manifest, not a dataset: give the directory `datagen run` wrote (its --out)"
            )
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError as exc:
            raise ManifestError(f"{path}: no dataset record here") from exc
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ManifestError(f"{path}: record is not valid JSON ({exc})") from exc
        if data.get("format") != RECORD_FORMAT or data.get("format_version") not in _READABLE_VERSIONS:
            raise ManifestError(
                f"{path}: not a {RECORD_FORMAT} v{RECORD_VERSION} record "
                f"(format {data.get('format')!r} v{data.get('format_version')!r})"
            )
        known = {"format", "format_version", "manifest", "manifest_hash", "shards", "failed", "plan"}
        return cls(
            directory=path.parent,
            manifest=with_added_defaults(data["manifest"]),
            shards=data["shards"],
            failed=data["failed"],
            extra={k: v for k, v in data.items() if k not in known},
            plan=data.get("plan", {}),
            format_version=data["format_version"],
        )

    def save(self) -> None:
        data = {
            "format": RECORD_FORMAT,
            "format_version": RECORD_VERSION,
            "dataset": self.manifest["dataset"]["name"],
            "manifest_hash": self.manifest_hash,
            "manifest": self.manifest,
            **self.extra,
            "versions": package_versions(),
            "code_version": code_version(),
            "plan": self.plan,
            "shards": sorted(self.shards, key=lambda s: (s["stage"], s["index"])),
            "failed": sorted(self.failed, key=lambda f: (f["stage"], f["key"])),
        }
        write_text_atomic(self.path, json.dumps(data, indent=1) + "\n")
        self.format_version = RECORD_VERSION

    def stage_shards(self, stage: str) -> list[dict[str, Any]]:
        return [s for s in self.shards if s["stage"] == stage]

    def stage_failed(self, stage: str) -> list[dict[str, Any]]:
        return [f for f in self.failed if f["stage"] == stage]

    def stage_entries(self, stage: str) -> dict[int, dict[str, Any]]:
        """Shard index → entry, over the finished shards of `stage`."""
        return {s["index"]: s for s in self.shards if s["stage"] == stage}

    def drop_shard(self, stage: str, index: int) -> None:
        """Forget shard `index` of `stage` and its failed items (the caller deletes the file)."""
        self.shards = [s for s in self.shards if not (s["stage"] == stage and s["index"] == index)]
        self.failed = [f for f in self.failed if not (f["stage"] == stage and f["shard"] == index)]

    def finish_shard(self, entry: dict[str, Any], failed: list[dict[str, Any]]) -> None:
        """Replace whatever the record held for this shard by `entry` and its failed items; save."""
        self.drop_shard(entry["stage"], entry["index"])
        self.shards.append(entry)
        self.failed.extend(failed)
        self.save()

    def item_locations(self, stage: str) -> dict[str, dict[str, Any]]:
        """Item key → shard entry, over the finished shards of `stage`."""
        return {key: s for s in self.stage_shards(stage) for key in s["items"]}

    def item_hashes(self, stage: str) -> dict[str, str]:
        """Item key → content hash, over the finished shards of `stage` (the items they hold)."""
        return {key: h for s in self.stage_shards(stage) for key, h in s.get("item_hashes", {}).items()}
