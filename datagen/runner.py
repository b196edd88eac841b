"""The job runner: stages as shards of work items, run in parallel through joblib, resumable.

The coordinator (this process) plans every stage and compares the plan with the record before it
writes anything: what changed in the inputs, which shards are missing or damaged. Then it takes
the dataset's lock (`datagen.lock`), sends the shards to (re)do to workers (joblib's process
backend locally, or a Dask cluster), renames each finished shard into the dataset and writes the
record after it. Workers write shard files under temporary names only; they never touch the
record. Interrupting at any moment loses at most the shards in flight: the next run deletes
their temporary files and redoes them, with the same content, because every item draws from its
own generator.

Each shard is a function of its inputs' content (`datagen.plan`): the record keeps the shard
assignment, the source files (with sha256) of each item and, per finished shard, the input
digest of each item. A run whose inputs differ from the record refuses and lists what changed;
`update=True` redoes exactly the items whose inputs changed, then everything whose inputs
changed because of that, and nothing else.
"""

from __future__ import annotations

import copy
import json
import os
import re
import time
import traceback
from collections.abc import Iterable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import joblib
from tqdm import tqdm

import datagen
from datagen.atomic import temporary_path
from datagen.errors import (
    DatagenError,
    InputsChanged,
    ItemError,
    ManifestError,
    SkippedItem,
    StorageError,
    UsageError,
    storage_error,
    warn,
)
from datagen.lock import check_unlocked, dataset_lock
from datagen.manifest import canonical_json, manifest_hash
from datagen.plan import assign, input_digest, own_digest, read_digest, shard_digest, source_changes
from datagen.progress import StageProgress, shard_reporter
from datagen.record import RECORD_NAME, RECORD_VERSION, Record
from datagen.schemas import validate_shard
from datagen.seeding import item_rng
from datagen.shards import Item, content_hashes, file_sha256, remove_temporaries, write_shard
from datagen.stage import Inputs, ItemContext, Stage, WorkItem
from datagen.verify import check_shard


@dataclass(frozen=True)
class ShardTask:
    """Everything a worker needs to produce one shard; picklable.

    `reads[i]` and `digests[i]` belong to `items[i]`; `input_hashes[stage][key]` is the content
    hash of each input item the shard reads (stored as its `input_content_hashes`).
    """

    stage: str
    index: int
    items: tuple[WorkItem, ...]
    reads: tuple[dict[str, list[str]], ...]
    digests: tuple[str, ...]
    directory: str
    manifest: dict[str, Any]
    locations: dict[str, dict[str, str]]
    input_hashes: dict[str, dict[str, str]]
    progress: bool = False  # report items done to the coordinator's bar (`datagen.progress`)


# Items done show as a decimal while a shard reports fractions of its current item.
BAR_FORMAT = "{l_bar}{bar}| {n:g}/{total_fmt} [{elapsed}<{remaining}, {rate_fmt}{postfix}]"


def shard_path(stage: Stage, index: int) -> str:
    """Path of shard `index` of `stage`, relative to the dataset directory."""
    return f"{stage.directory}/{stage.name}-{index:05d}.h5"


def run_shard(task: ShardTask) -> dict[str, Any]:
    """Worker side: process the items of one shard, write it, return its record entry."""
    from datagen.stages import get_stage

    stage = get_stage(task.stage)
    manifest = task.manifest
    params = stage.params(manifest)
    seed = manifest["dataset"]["seed"]
    directory = Path(task.directory)
    inputs = Inputs(
        directory=directory,
        locations=task.locations,
        schemas={s: (get_stage(s).schema, get_stage(s).schema_version) for s in stage.inputs},
    )
    started = time.perf_counter()
    items: dict[str, Item] = {}
    failed = []
    skipped: dict[str, str] = {}
    report = shard_reporter(directory, stage.name, task.index) if task.progress else None
    try:
        for done, (work, reads) in enumerate(zip(task.items, task.reads, strict=True)):
            watched = (
                {"progress": lambda f, done=done: report(done + min(max(f, 0.0), 1.0))} if report else {}
            )
            ctx = ItemContext(
                params=params,
                manifest=manifest,
                rng=item_rng(seed, stage.name, work.key),
                inputs=inputs,
                reads=reads,
                **watched,
            )
            try:
                items[work.key] = stage.process(work, ctx)
            except SkippedItem as exc:  # InputFailed included: one failure is counted once
                skipped[work.key] = str(exc)
            except ItemError as exc:
                failed.append({"stage": stage.name, "key": work.key, "shard": task.index, "reason": str(exc)})
            except Exception as exc:  # a bug or a library failure: keep the run going, keep the evidence
                reason = f"{type(exc).__name__}: {exc} [{traceback.format_exc(limit=-3).strip()}]"
                failed.append({"stage": stage.name, "key": work.key, "shard": task.index, "reason": reason})
            if report:
                report(done + 1)
    finally:
        inputs.close()
    rel = shard_path(stage, task.index)
    digests = dict(zip((w.key for w in task.items), task.digests, strict=True))
    attrs = {
        "schema": stage.schema,
        "schema_version": stage.schema_version,
        "stage": stage.name,
        "datagen_version": datagen.__version__,
        "manifest_hash": manifest_hash(manifest),
        "seed": seed,
        "input_content_hashes": canonical_json(task.input_hashes),
        "item_inputs": canonical_json(digests),
        "failed_items": canonical_json(sorted(f["key"] for f in failed)),
        "skipped_items": canonical_json(skipped),
        "params": canonical_json(params),
        **stage.shard_attrs(manifest),
    }
    # Under a temporary name: only the coordinator, which holds the dataset's lock, renames it into
    # the dataset (so a worker that outlives a killed coordinator cannot overwrite a newer shard).
    path = temporary_path(directory / rel)
    try:
        write_shard(
            path,
            group=stage.group,
            items=items,
            attrs=attrs,
            compression=stage.shard_compression(manifest),
        )
    except OSError as exc:
        raise storage_error(exc, directory / rel) from None
    shard_hash, item_hashes = content_hashes(path)
    entry = {
        "stage": stage.name,
        "index": task.index,
        "path": rel,
        "items": sorted(items),
        "sha256": file_sha256(path),
        "content_hash": shard_hash,
        "size": path.stat().st_size,
        "seconds": round(time.perf_counter() - started, 3),
        "inputs_digest": shard_digest([w.key for w in task.items], digests),
        "item_hashes": item_hashes,
    }
    if skipped:
        entry["skipped"] = skipped
    return {"entry": entry, "failed": failed, "written": str(path)}


def plan_stages(manifest: dict[str, Any], stages: list[Stage]) -> dict[str, list[WorkItem]]:
    """Work items of every stage of the manifest, in pipeline order."""
    from datagen.stages import get_stage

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


@contextmanager
def _backend(backend: str, scheduler: str | None) -> Iterator[None]:
    if backend == "local":
        yield
        return
    try:
        from dask.distributed import Client
    except ImportError as exc:
        raise UsageError("the dask backend needs `pip install datagen[cluster]`") from exc
    with Client(scheduler), joblib.parallel_config(backend="dask"):
        yield


def worker_count(jobs: int, backend: str = "local") -> int:
    """Validated `--jobs`: N ≥ 1, or -1 for one per core (-2 all but one, ...).

    Locally, more workers than cores only add processes (every stage is CPU-bound), so a larger
    count is capped at the core count with a warning.
    """
    if backend == "dask":
        return jobs if jobs > 0 else -1
    cores = joblib.cpu_count()
    count = jobs if jobs > 0 else cores + 1 + jobs
    if jobs == 0 or count < 1:
        raise UsageError(
            f"--jobs {jobs}: give the number of worker processes (1 or more), or -1 for one per core "
            f"({cores} here)"
        )
    if count > cores:
        warn(f"--jobs {jobs} is more than the {cores} cores of this machine; using {cores}")
        count = cores
    return count


@dataclass
class _Survey:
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


def run(
    manifest: dict[str, Any],
    out: Path,
    *,
    stages: Iterable[str] | None = None,
    jobs: int = 1,
    backend: str = "local",
    scheduler: str | None = None,
    retry_failed: bool = False,
    update: bool = False,
    repair: bool = False,
    rebuild_record: bool = False,
    base: Record | None = None,
    progress: bool = True,
) -> Record:
    """Run the manifest's stages (or the named subset) into `out`; return the final record.

    `update`: redo the items whose inputs changed (and what depends on them) instead of refusing;
    `repair`: re-verify every shard (sha256, schema, content hash) and redo those that fail;
    `rebuild_record`: re-adopt the shards of a directory whose record was lost, after verifying
    them; `base`: the record being regenerated (its shard assignment is reproduced, and any
    difference in its inputs is refused). Raises a DatagenError, before anything is created,
    for bad options, a bad manifest, a missing upstream stage or changed inputs.
    """
    from datagen.stages import get_stage

    out = Path(out)
    if backend not in ("local", "dask"):
        raise UsageError(f"unknown backend {backend!r} (local or dask)")
    if backend == "dask" and not scheduler:
        raise UsageError("--backend dask needs --scheduler ADDRESS (e.g. tcp://10.0.0.1:8786)")
    if base is not None and update:
        raise UsageError(
            "regenerate reproduces a record and has no --update; to build a changed dataset run its "
            "manifest with --update"
        )
    n_jobs = worker_count(jobs, backend)
    wanted = list(stages) if stages else list(manifest["dataset"]["stages"])
    unknown = [s for s in wanted if s not in manifest["dataset"]["stages"]]
    if unknown:
        raise ManifestError(f"stage(s) {unknown} are not in this manifest's dataset.stages")
    every = [get_stage(s) for s in manifest["dataset"]["stages"]]
    ordered = [s for s in every if s.name in wanted]
    options = {"update": update, "repair": repair, "retry_failed": retry_failed, "rebuild": rebuild_record}

    if out.is_dir():
        check_unlocked(out)
    survey = _survey(manifest, out, every, ordered, None, base=base, **options)
    if survey.nothing_to_do():
        n_shards = sum(len(survey.record.stage_shards(s.name)) for s in ordered)
        print(f"{out}: complete, nothing to do ({n_shards} shards checked by size)", flush=True)
        return survey.record
    created = _make_directory(out)
    try:
        with dataset_lock(out):
            # Again, as the writer: the record may have changed meanwhile (source files did not:
            # the objects stage checks each file's sha256 against its plan when it reads it).
            survey = _survey(manifest, out, every, ordered, survey.planned, base=base, **options)
            record = _apply(survey, out)
            try:
                with _backend(backend, scheduler):
                    for stage in ordered:
                        _run_stage(stage, survey, record, n_jobs, retry_failed, progress)
            except BaseException:
                with suppress(OSError):  # shards written but never renamed in (not part of the dataset)
                    remove_temporaries(out)
                raise
    finally:
        if created:
            with suppress(OSError):
                out.rmdir()  # only if still empty: nothing was written
    return record


def _make_directory(out: Path) -> bool:
    """Create `out` (and its parents) if missing; True if this call created it."""
    if out.exists():
        if not out.is_dir():
            raise StorageError(f"{out}: exists and is not a directory; choose another --out")
        return False
    try:
        out.mkdir(parents=True)
    except OSError as exc:
        raise storage_error(exc, out) from None
    return True


def _shard_files(out: Path) -> list[Path]:
    return sorted(out.glob("*/*.h5")) if out.is_dir() else []


def _survey(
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
) -> _Survey:
    planned = planned or plan_stages(manifest, every)
    record, on_disk, delete = _open_record(manifest, out, every, planned, base=base, rebuild=rebuild)
    last = max(every.index(s) for s in ordered)
    relevant = every[: last + 1]  # the wanted stages and every stage they read, directly or not
    wanted = {s.name for s in ordered}
    survey = _Survey(
        record=record, on_disk=on_disk, planned=planned, groups={}, plan={}, delete=delete, wanted=wanted
    )
    for stage in relevant:
        _survey_stage(survey, stage, manifest, repair=repair, wanted=stage.name in wanted)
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


def _on_disk(directory: Path, entry: dict[str, Any] | None) -> bool:
    """The shard of a record entry is on disk with its recorded size (cheap: no reading)."""
    if entry is None:
        return False
    path = directory / entry["path"]
    return path.is_file() and path.stat().st_size == entry.get("size")


def _survey_stage(
    survey: _Survey, stage: Stage, manifest: dict[str, Any], *, repair: bool, wanted: bool
) -> None:
    """Fill the survey for one stage: its new plan, what changed since the record, shards to (re)do."""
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

    reported: set[str] = set()  # items whose change is already listed by file
    if recorded.get("shards") is not None:
        old_keys = {k for g in recorded["shards"] for k in g}
        added = [k for k in items if k not in old_keys]
        removed = sorted(old_keys - set(items))
        if stage.inputs:  # its items follow its inputs': say how many, the root stage says which
            if added or removed:
                survey.changes.append(f"{name}: {len(added)} item(s) added, {len(removed)} removed")
        else:
            before = recorded.get("sources", {})
            survey.changes += source_changes(name, items, before, added, removed)
            reported = {k for k, w in items.items() if before.get(k, []) != [list(s) for s in w.sources]}

    _, digests, _ = _item_inputs(stage, items, record, manifest)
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


def _item_inputs(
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
        sources = {w.key: [list(s) for s in w.sources] for w in planned[stage.name] if w.sources}
        if sources:  # today's files: an item made from other ones shows by its input digest
            record.plan[stage.name]["sources"] = sources
    return refused


def _apply(survey: _Survey, out: Path) -> Record:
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


def _run_stage(
    stage: Stage, survey: _Survey, record: Record, jobs: int, retry_failed: bool, progress: bool
) -> None:
    manifest = record.manifest
    items = {w.key: w for w in survey.planned[stage.name]}
    groups = survey.groups[stage.name]
    for dep in stage.inputs:
        done = record.stage_entries(dep)
        missing = [
            i for i, g in enumerate(survey.groups[dep]) if g and not _on_disk(record.directory, done.get(i))
        ]
        if missing:
            raise ManifestError(
                f"stage {stage.name!r} reads {dep!r}, which has {len(missing)} unfinished shard(s); "
                f"run {dep!r} first"
            )
    reads_of, digests, hashes = _item_inputs(stage, items, record, manifest)
    locations = {dep: {k: s["path"] for k, s in record.item_locations(dep).items()} for dep in stage.inputs}
    entries = record.stage_entries(stage.name)
    pending, changed = set(), 0
    for index, group in enumerate(groups):
        if not group:
            continue
        entry = entries.get(index)
        if not _on_disk(record.directory, entry):
            pending.add(index)
        elif entry.get("inputs_digest") != shard_digest(group, digests):
            pending.add(index)  # its inputs changed: by --update, or by shards redone in this run
            changed += 1
    if retry_failed:
        pending |= {f["shard"] for f in record.stage_failed(stage.name)}
    tasks = []
    for index in sorted(pending):
        group = groups[index]
        reads = tuple(reads_of[k] for k in group)
        needed = {
            dep: sorted({k for r in reads for k in r.get(dep, ())} & set(locations[dep]))
            for dep in stage.inputs
        }
        tasks.append(
            ShardTask(
                stage=stage.name,
                index=index,
                items=tuple(items[k] for k in group),
                reads=reads,
                digests=tuple(digests[k] for k in group),
                directory=str(record.directory),
                manifest=manifest,
                locations={dep: {k: locations[dep][k] for k in keys} for dep, keys in needed.items()},
                input_hashes={dep: {k: hashes[dep][k] for k in keys} for dep, keys in needed.items()},
                progress=progress,
            )
        )
    n_shards = sum(1 for g in groups if g)
    skipped = len(items) - sum(len(groups[i]) for i in pending)
    started = time.perf_counter()
    n_ok = n_failed = n_skipped = 0
    bar = tqdm(
        total=len(items),
        initial=skipped,
        desc=stage.name,
        unit="item",
        disable=not progress,
        leave=True,
        bar_format=BAR_FORMAT,
    )
    board = StageProgress(bar, record.directory, stage.name) if progress and tasks else None
    try:
        if tasks:
            results = joblib.Parallel(n_jobs=jobs, return_as="generator_unordered")(
                joblib.delayed(run_shard)(t) for t in tasks
            )
            for result in results:
                final = record.directory / result["entry"]["path"]
                try:
                    os.replace(result["written"], final)
                except OSError as exc:
                    raise storage_error(exc, final) from None
                try:
                    record.finish_shard(result["entry"], result["failed"])
                except StorageError:  # the record could not list it: it is not part of the dataset
                    final.unlink(missing_ok=True)
                    raise
                n_ok += len(result["entry"]["items"])
                n_failed += len(result["failed"])
                n_skipped += len(result["entry"].get("skipped", {}))
                n_done = len(groups[result["entry"]["index"]])
                if board:
                    board.shard_done(stage.name, result["entry"]["index"], n_done)
                else:
                    bar.update(n_done)
    finally:
        if board:
            board.close()
        else:
            bar.close()
    seconds = time.perf_counter() - started
    rate = (n_ok + n_failed + n_skipped) / seconds if seconds > 0 and tasks else 0.0
    total_failed = len(record.stage_failed(stage.name))
    redone = f", {changed} of them because their inputs changed" if changed else ""
    print(
        f"{stage.name}: {len(items)} items in {n_shards} shards; ran {len(tasks)} shards{redone} "
        f"({n_ok} ok, {n_failed} failed, {n_skipped} skipped) in {seconds:.1f} s ({rate:.2f} items/s); "
        f"{skipped} items already done; {total_failed} failed in total",
        flush=True,
    )
