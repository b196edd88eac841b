"""What a run would do, found before anything is written: the plan of every stage against the record and
the files on disk (missing, damaged or foreign shards, changed inputs), and the adoption of shards a
record lost (`--rebuild-record`).
"""

from __future__ import annotations

import copy
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py

from datagen.errors import (
    DatagenError,
    InputsChanged,
    ManifestError,
    UsageError,
)
from datagen.pipeline.manifest import manifest_hash
from datagen.pipeline.plan import assign, input_digest, own_digest, read_digest, shard_digest, source_changes
from datagen.pipeline.record import RECORD_NAME, RECORD_VERSION, Record
from datagen.pipeline.shards import ShardReader, content_hashes, file_sha256, remove_temporaries
from datagen.pipeline.stage import Stage, WorkItem
from datagen.pipeline.verify import check_shard
from datagen.schemas import validate_shard


def plan_stages(manifest: dict[str, Any], stages: list[Stage]) -> dict[str, list[WorkItem]]:
    """Work items of every stage of the manifest, in pipeline order."""
    from datagen.pipeline.registry import get_stage

    planned: dict[str, list[WorkItem]] = {}
    for name in manifest["dataset"]["stages"]:
        stage = get_stage(name)
        upstream = {}
        for dep in stage.inputs:
            if dep not in planned:
                raise ManifestError(f"stage {name!r} reads {dep!r}, which is not in dataset.stages before it")
            upstream[dep] = [w.key for w in planned[dep]]
        planned[name] = stage.plan(manifest, upstream)
    return {s.name: planned[s.name] for s in stages}


def as_recorded(
    planned: dict[str, list[WorkItem]], recorded: dict[str, Any], stages: list[Stage]
) -> dict[str, list[WorkItem]]:
    """`planned` (stage name → items) with each item's source files named as the record's plan
    (`recorded`: {stage: {"sources": {key: [[path, sha256], ...]}}}) names them, where the stage
    finds those names the same files (`Stage.as_recorded`): a record keeps its digests in another
    install."""
    out = dict(planned)
    for stage in stages:
        sources = recorded.get(stage.name, {}).get("sources", {})
        if stage.as_recorded is not None and sources and stage.name in planned:
            out[stage.name] = [
                stage.as_recorded(w, sources[w.key]) if w.key in sources else w for w in planned[stage.name]
            ]
    return out


def plan_changes(
    stage: Stage, items: dict[str, WorkItem], recorded: dict[str, Any], fixed: set[str] = frozenset()
) -> list[str]:
    """Lines naming how the items `stage` plans now (key → item) differ from its plan in the record
    (`recorded`: {"shards", "sources"}; nothing for a stage not started): a stage that reads others
    counts the items added and removed, the root stage names them and every source file edited or
    moved (`source_changes`), but those of the items in `fixed` (failed items being retried)."""
    if recorded.get("shards") is None:
        return []
    old_keys = {k for g in recorded["shards"] for k in g}
    added = [k for k in items if k not in old_keys]
    removed = sorted(old_keys - set(items))
    if stage.inputs:  # its items follow its inputs': say how many, the root stage says which
        return (
            [f"{stage.name}: {len(added)} item(s) added, {len(removed)} removed"] if added or removed else []
        )
    kept = {k: w for k, w in items.items() if k not in fixed}
    return source_changes(stage.name, kept, recorded.get("sources", {}), added, removed)


@dataclass
class Survey:
    """What a run would do, found without writing anything."""

    record: Record
    on_disk: bool
    planned: dict[str, list[WorkItem]]
    groups: dict[str, list[list[str]]]
    plan: dict[str, dict[str, Any]]
    changes: list[str] = field(default_factory=list)
    wanted: set[str] = field(default_factory=set)
    pending: dict[str, set[int]] = field(default_factory=dict)
    dropped: list[tuple[str, int]] = field(default_factory=list)
    delete: dict[Path, str] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    def nothing_to_do(self) -> bool:
        record = self.record
        return (
            self.on_disk
            and not self.changes
            and not any(self.pending.get(stage) for stage in self.wanted)
            and not self.dropped
            and not self.delete
            and all(record.extra.get(k) == v for k, v in self.extra.items())
            and all(record.plan.get(stage) == plan for stage, plan in self.plan.items())
        )


def _shard_files(out: Path) -> list[Path]:
    return sorted(out.glob("*/*.h5")) if out.is_dir() else []


def survey_run(
    manifest: dict[str, Any],
    out: Path,
    every: list[Stage],
    ordered: list[Stage],
    planned: dict[str, list[WorkItem]] | None,
    *,
    base: Record | None,
    update: bool,
    repair: bool,
    retry_failed: bool,
    rebuild: bool,
) -> Survey:
    planned = planned or plan_stages(manifest, every)
    record, on_disk, delete = _open_record(manifest, out, every, planned, base=base, rebuild=rebuild)
    planned = as_recorded(planned, record.plan, every)
    last = max(every.index(s) for s in ordered)
    relevant = every[: last + 1]  # the wanted stages and every stage they read, directly or not
    wanted = {s.name for s in ordered}
    survey = Survey(
        record=record, on_disk=on_disk, planned=planned, groups={}, plan={}, delete=delete, wanted=wanted
    )
    for stage in relevant:
        _survey_stage(
            survey, stage, manifest, repair=repair, wanted=stage.name in wanted, retry_failed=retry_failed
        )
        if retry_failed and stage.name in wanted:
            survey.pending[stage.name] |= {f["shard"] for f in record.stage_failed(stage.name)}
        if stage.record_extra is not None and stage.name in wanted:
            survey.extra.update(stage.record_extra(manifest, planned[stage.name]))
    if survey.changes and not update:
        raise _changes_error(out, survey.changes, base)
    for stage in ordered:
        for dep in stage.inputs:
            if dep in wanted:
                continue
            missing = survey.pending.get(dep, set())
            if missing:
                raise ManifestError(
                    f"stage {stage.name!r} reads {dep!r}, which has {len(missing)} unfinished shard(s) "
                    f"in {out}; run {dep!r} first (add it to --stages, or leave --stages out)"
                )
    return survey


def _open_record(
    manifest: dict[str, Any],
    out: Path,
    every: list[Stage],
    planned: dict[str, list[WorkItem]],
    *,
    base: Record | None,
    rebuild: bool,
) -> tuple[Record, bool, dict[Path, str]]:
    """(record, whether it is on disk, shard files to delete) for `out`, refusing what can't be used."""
    if (out / RECORD_NAME).exists():
        if rebuild:
            raise UsageError(f"--rebuild-record: {out / RECORD_NAME} exists; there is nothing to rebuild")
        record = Record.load(out)
        record.check_manifest(manifest)
        if record.format_version < RECORD_VERSION:
            raise ManifestError(
                f"{record.path}: record format {record.format_version} was written by an older datagen and "
                f"lacks the input digests this one checks; regenerate it into a new directory: "
                f"datagen regenerate {record.path} --out NEW_DIR"
            )
        return record, True, {}
    record = Record(directory=out, manifest=manifest, plan=copy.deepcopy(base.plan) if base else {})
    shards = _shard_files(out)
    if shards and not rebuild:
        raise DatagenError(
            f"{out}: shards exist but no record ({RECORD_NAME}): use --rebuild-record to re-adopt them "
            "after verification, or a new --out"
        )
    delete = _adopt(record, every, planned) if shards else {}
    return record, False, delete


def shard_on_disk(directory: Path, entry: dict[str, Any] | None) -> bool:
    """The shard of a record entry is on disk with its recorded size (cheap: no reading)."""
    if entry is None:
        return False
    path = directory / entry["path"]
    return path.is_file() and path.stat().st_size == entry.get("size")


def _survey_stage(
    survey: Survey, stage: Stage, manifest: dict[str, Any], *, repair: bool, wanted: bool, retry_failed: bool
) -> None:
    """Fill the survey for one stage: its new plan, what changed since the record, shards to (re)do.

    With `retry_failed`, an edited source file of an item that failed (a mesh fixed after its
    failure) is the fix being retried, not a change to refuse: its shard is redone from the new file."""
    record = survey.record
    name = stage.name
    items = {w.key: w for w in survey.planned[name]}
    recorded = record.plan.get(name, {})
    groups = assign(list(items), recorded.get("shards"), stage.params(manifest)["shard_size"])
    survey.groups[name] = groups
    if wanted:
        plan: dict[str, Any] = {"shards": groups}
        sources = {k: [list(s) for s in w.sources] for k, w in items.items() if w.sources}
        if sources:
            plan["sources"] = sources
        survey.plan[name] = plan

    fixed = {f["key"] for f in record.stage_failed(name)} if retry_failed and wanted else set()
    survey.changes += plan_changes(stage, items, recorded, fixed)
    reported: set[str] = set()  # items whose change is already listed by file
    if recorded.get("shards") is not None and not stage.inputs:
        before = recorded.get("sources", {})
        reported = {k for k, w in items.items() if before.get(k, []) != [list(s) for s in w.sources]}

    _, digests, _ = item_inputs(stage, items, record, manifest)
    entries = record.stage_entries(name)
    old_groups = recorded.get("shards") or []
    stale, pending = [], set()
    for index, group in enumerate(groups):
        entry = entries.get(index)
        if not group:
            if entry is not None and wanted:
                survey.dropped.append((name, index))
            continue
        if entry is None:
            pending.add(index)
            continue
        problems = check_shard(record.directory, entry, deep=repair and wanted)
        if problems:
            pending.add(index)
            path = record.directory / entry["path"]
            if wanted and path.exists():
                survey.delete[path] = problems[0].split(": ", 1)[-1]
            continue
        if entry.get("inputs_digest") != shard_digest(group, digests):
            pending.add(index)
            if index < len(old_groups) and old_groups[index] == group:  # else reported as added/removed
                stale += _changed_items(record.directory / entry["path"], group, digests)
    stale = [k for k in stale if k not in reported]
    if stale:
        listed = ", ".join(stale[:4]) + (", ..." if len(stale) > 4 else "")
        what = (
            "made from input items that changed since" if stage.inputs else "made from other sources than now"
        )
        survey.changes.append(f"{name}: {len(stale)} item(s) {what} ({listed})")
    if repair and wanted:
        listed = {(record.directory / e["path"]).resolve() for e in record.stage_shards(name)}
        pattern = re.compile(rf"{re.escape(name)}-\d+\.h5")
        for path in sorted((record.directory / stage.directory).glob(f"{name}-*.h5")):
            if pattern.fullmatch(path.name) and path.resolve() not in listed:
                survey.delete[path] = "not listed in the record"
    survey.pending[name] = pending


def _changed_items(path: Path, group: list[str], digests: dict[str, str]) -> list[str]:
    """The items of a shard whose input digest differs from the one it was made with (`item_inputs`)."""
    try:
        with h5py.File(path, "r") as f:
            made = json.loads(f.attrs["item_inputs"])
    except (OSError, KeyError, ValueError):
        return list(group)
    return [k for k in group if made.get(k) != digests[k]]


def item_inputs(
    stage: Stage, items: dict[str, WorkItem], record: Record, manifest: dict[str, Any]
) -> tuple[dict[str, dict[str, list[str]]], dict[str, str], dict[str, dict[str, str]]]:
    """(reads, input digest, input content hashes) of every item, from the record's input items."""
    hashes = {dep: record.item_hashes(dep) for dep in stage.inputs}
    available = {dep: sorted(hashes[dep]) for dep in stage.inputs}
    cache: dict[tuple[str, int], tuple[list[str], str]] = {}  # keeps each list alive, so ids stay unique
    reads_of, digests = {}, {}
    for key, work in items.items():
        reads = stage.item_reads(work, available, manifest)
        parts = {}
        for dep, keys in reads.items():
            if (dep, id(keys)) not in cache:
                cache[(dep, id(keys))] = (keys, read_digest(keys, hashes[dep]))
            parts[dep] = cache[(dep, id(keys))][1]
        reads_of[key] = reads
        digests[key] = input_digest(own_digest(stage.name, work), parts)
    return reads_of, digests, hashes


def _changes_error(out: Path, changes: list[str], base: Record | None) -> InputsChanged:
    shown = changes[:12] + ([f"... and {len(changes) - 12} more"] if len(changes) > 12 else [])
    body = "\n".join(f"  {line}" for line in shown)
    if base is not None:
        return InputsChanged(
            f"regenerate: {base.path} cannot be reproduced, its inputs changed since it was built:\n{body}\n"
            "restore those files, or build the changed dataset with `datagen run MANIFEST --out NEW_DIR`"
        )
    return InputsChanged(
        f"{out}: the inputs changed since this dataset was built:\n{body}\n"
        "to go on, either give a new --out (a new dataset), or rerun with --update to redo exactly the "
        "affected items and everything downstream of them"
    )


_ADOPT_ATTRS = ("manifest_hash", "item_inputs", "failed_items", "skipped_items")


def _adopt(record: Record, every: list[Stage], planned: dict[str, list[WorkItem]]) -> dict[Path, str]:
    """Re-adopt the shards of a directory without record (`--rebuild-record`); return those refused.

    A shard is adopted when it matches its schema, was made from this manifest, and lists the
    items assigned to it (`item_inputs`); its items keep their shard. The input digests it carries
    are then checked like any recorded shard's. Shards of another manifest stop the rebuild.
    """
    manifest = record.manifest
    wanted_hash = manifest_hash(manifest)
    refused: dict[Path, str] = {}
    for stage in every:
        keys = [w.key for w in planned[stage.name]]
        fresh = assign(keys, None, stage.params(manifest)["shard_size"])
        adopted: dict[int, list[str]] = {}
        named: dict[str, list[list[str]]] = {}  # the source files the adopted items name
        pattern = re.compile(rf"{re.escape(stage.name)}-(\d+)\.h5")
        for path in sorted((record.directory / stage.directory).glob(f"{stage.name}-*.h5")):
            match = pattern.fullmatch(path.name)
            if not match:
                continue
            try:
                with h5py.File(path, "r") as f:
                    attrs = {k: f.attrs[k] for k in _ADOPT_ATTRS}
            except (OSError, KeyError) as exc:
                refused[path] = f"not adoptable ({type(exc).__name__}: {exc})"
                continue
            found = attrs["manifest_hash"]
            found = found.decode() if isinstance(found, bytes) else str(found)
            if found != wanted_hash:
                raise ManifestError(
                    f"{path}: made from another manifest (hash {found[:12]}, given {wanted_hash[:12]}); "
                    "choose a new --out"
                )
            problems = validate_shard(path)
            if problems:
                refused[path] = problems[0].split(": ", 1)[-1]
                continue
            if stage.item_sources is not None:
                with ShardReader(path, stage.schema, stage.schema_version) as shard:
                    held = shard.keys()  # its items' attributes only, not their arrays
                    named.update({key: stage.item_sources(shard.item_attrs(key)) for key in held})
            index = int(match.group(1))
            inputs = json.loads(attrs["item_inputs"])
            skipped = json.loads(attrs["skipped_items"])
            shard_hash, item_hashes = content_hashes(path)
            entry = {
                "stage": stage.name,
                "index": index,
                "path": path.relative_to(record.directory).as_posix(),
                "items": sorted(item_hashes),
                "sha256": file_sha256(path),
                "content_hash": shard_hash,
                "size": path.stat().st_size,
                "seconds": 0.0,
                "inputs_digest": shard_digest([k for k in keys if k in inputs], inputs),
                "item_hashes": item_hashes,
            }
            if skipped:
                entry["skipped"] = skipped
            record.shards.append(entry)
            reason = "failed before the record was lost (the reason was not kept); --retry-failed redoes it"
            record.failed += [
                {"stage": stage.name, "key": k, "shard": index, "reason": reason}
                for k in json.loads(attrs["failed_items"])
            ]
            adopted[index] = [k for k in keys if k in inputs]
        if not adopted:
            continue
        claimed = {k for group in adopted.values() for k in group}
        fresh += [[]] * (max(adopted) + 1 - len(fresh))
        groups = [adopted.get(i, [k for k in g if k not in claimed]) for i, g in enumerate(fresh)]
        record.plan[stage.name] = {"shards": groups}
        # today's files: an item made from other ones shows by its input digest; an adopted
        # item's own names, where it names its files otherwise (`Stage.as_recorded` takes them)
        sources = {
            w.key: named.get(w.key, [list(s) for s in w.sources]) for w in planned[stage.name] if w.sources
        }
        if sources:
            record.plan[stage.name]["sources"] = sources
    return refused


def apply_survey(survey: Survey, out: Path) -> Record:
    """As the lock holder: clear leftovers, delete damaged and dropped shards, save the new plan."""
    record = survey.record
    remove_temporaries(out)
    for path, reason in survey.delete.items():
        print(f"removing {path}: {reason}", flush=True)
        path.unlink(missing_ok=True)
    for stage_name, index in survey.dropped:
        entry = record.stage_entries(stage_name)[index]
        (out / entry["path"]).unlink(missing_ok=True)
        record.drop_shard(stage_name, index)
    record.plan.update(survey.plan)
    record.extra.update(survey.extra)
    record.save()
    return record
