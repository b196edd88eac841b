"""The job runner: stages as shards of work items, run in parallel through joblib, resumable.

The coordinator (this process) plans every stage and compares the plan with the record before it
writes anything: what changed in the inputs, which shards are missing or damaged. Then it takes
the dataset's lock (`datagen.pipeline.lock`), sends the shards to (re)do to workers (joblib's process
backend locally, or a Dask cluster), renames each finished shard into the dataset and writes the
record after it. Workers write shard files under temporary names only; they never touch the
record. Interrupting at any moment loses at most the shards in flight: the next run deletes
their temporary files and redoes them, with the same content, because every item draws from its
own generator.

Each shard is a function of its inputs' content (`datagen.pipeline.plan`): the record keeps the shard
assignment, the source files (with sha256) of each item and, per finished shard, the input
digest of each item. A run whose inputs differ from the record refuses and lists what changed;
`update=True` redoes exactly the items whose inputs changed, then everything whose inputs
changed because of that, and nothing else.
"""

from __future__ import annotations

import os
import sys
import time
import traceback
import warnings
from collections.abc import Iterable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import joblib
from tqdm import tqdm

import datagen
from datagen.errors import (
    ItemError,
    ManifestError,
    SkippedItem,
    StorageError,
    UsageError,
    storage_error,
    warn,
)
from datagen.pipeline.atomic import temporary_path
from datagen.pipeline.heap import keep_freed_memory
from datagen.pipeline.lock import check_unlocked, dataset_lock
from datagen.pipeline.manifest import canonical_json, manifest_hash
from datagen.pipeline.plan import shard_digest
from datagen.pipeline.progress import StageProgress, shard_reporter
from datagen.pipeline.record import FAILURE_LOG, Record, one_line
from datagen.pipeline.shards import Item, content_hashes, file_sha256, remove_temporaries, write_shard
from datagen.pipeline.stage import Inputs, ItemContext, Stage, WorkItem
from datagen.pipeline.survey import Survey, apply_survey, item_inputs, shard_on_disk, survey_run
from datagen.schemas import hashed_view
from datagen.seeding import item_rng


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
    progress: bool = False  # report items done to the coordinator's bar (`datagen.pipeline.progress`)


# Items done show as a decimal while a shard reports fractions of its current item.
BAR_FORMAT = "{l_bar}{bar}| {n:g}/{total_fmt} [{elapsed}<{remaining}, {rate_fmt}{postfix}]"


def shard_path(stage: Stage, index: int) -> str:
    """Path of shard `index` of `stage`, relative to the dataset directory."""
    return f"{stage.directory}/{stage.name}-{index:05d}.h5"


def run_shard(task: ShardTask) -> dict[str, Any]:
    """Worker side: process the items of one shard, write it, return its record entry."""
    from datagen.pipeline.registry import get_stage

    keep_freed_memory()  # NumPy's temporaries reused, not faulted in again item after item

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
    started, cpu_started = time.perf_counter(), time.process_time()
    items: dict[str, Item] = {}
    failed = []
    tracebacks: dict[str, str] = {}  # of the items failed by an unexpected exception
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
                reason = one_line(str(exc))
                failed.append({"stage": stage.name, "key": work.key, "shard": task.index, "reason": reason})
            except Exception as exc:  # a bug or a library failure: keep the run going, keep the evidence
                log = directory / FAILURE_LOG
                reason = f"{type(exc).__name__}: {one_line(str(exc))} (traceback in {log})"
                failed.append({"stage": stage.name, "key": work.key, "shard": task.index, "reason": reason})
                tracebacks[work.key] = traceback.format_exc()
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
        # as hashed: keys the layout gained later stay out at their default, so shards match old builds
        "params": canonical_json(stage.params(hashed_view(manifest))),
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
        "cpu_seconds": round(time.process_time() - cpu_started, 3),  # of this worker: what `plan` reads
        "inputs_digest": shard_digest([w.key for w in task.items], digests),
        "item_hashes": item_hashes,
    }
    if skipped:
        entry["skipped"] = skipped
    return {"entry": entry, "failed": failed, "tracebacks": tracebacks, "written": str(path)}


def _dask_client() -> Any:
    """dask.distributed's Client, or UsageError saying how to install it (checked before any work)."""
    try:
        from dask.distributed import Client
    except ImportError as exc:
        raise UsageError('the dask backend needs the cluster extra: pip install -e ".[cluster]"') from exc
    return Client


@contextmanager
def _backend(backend: str, scheduler: str | None) -> Iterator[None]:
    if backend == "local":
        yield
        return
    with _dask_client()(scheduler), joblib.parallel_config(backend="dask"):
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
    debug: bool = False,
) -> Record:
    """Run the manifest's stages (or the named subset) into `out`; return the final record.

    `update`: redo the items whose inputs changed (and what depends on them) instead of refusing;
    `repair`: re-verify every shard (sha256, schema, content hash) and redo those that fail;
    `rebuild_record`: re-adopt the shards of a directory whose record was lost, after verifying
    them; `base`: the record being regenerated (its shard assignment is reproduced, and any
    difference in its inputs is refused); `debug`: print the traceback of an item that failed by
    an unexpected exception (it goes to DIR/failures.log in any case). Raises a DatagenError,
    before anything is created, for bad options, a bad manifest, a missing upstream stage or changed inputs.
    """
    from datagen.pipeline.registry import get_stage

    out = Path(out)
    if backend not in ("local", "dask"):
        raise UsageError(f"unknown backend {backend!r} (local or dask)")
    if backend == "dask" and not scheduler:
        raise UsageError("--backend dask needs --scheduler ADDRESS (e.g. tcp://10.0.0.1:8786)")
    if backend == "dask":
        _dask_client()  # a missing extra is a system failure: it creates nothing
    if base is not None and update:
        raise UsageError(
            "regenerate reproduces a record and has no --update; to build a changed dataset run its "
            "manifest with --update"
        )
    n_jobs = worker_count(jobs, backend)
    wanted = list(stages) if stages else list(manifest["dataset"]["stages"])
    unknown = [s for s in wanted if s not in manifest["dataset"]["stages"]]
    if unknown:
        raise UsageError(
            f"--stages: {', '.join(unknown)} not among this manifest's stages "
            f"({', '.join(manifest['dataset']['stages'])})"
        )
    every = [get_stage(s) for s in manifest["dataset"]["stages"]]
    ordered = [s for s in every if s.name in wanted]
    options = {"update": update, "repair": repair, "retry_failed": retry_failed, "rebuild": rebuild_record}

    if out.is_dir():
        check_unlocked(out)
    survey = survey_run(manifest, out, every, ordered, None, base=base, **options)
    if survey.nothing_to_do():
        n_shards = sum(len(survey.record.stage_shards(s.name)) for s in ordered)
        how = "sha256" if repair else "size"  # --repair re-verifies every shard's content
        print(f"{out}: complete, nothing to do ({n_shards} shards checked by {how})", flush=True)
        return survey.record
    created = _make_directory(out)
    try:
        with dataset_lock(out):
            # Again, as the writer: the record may have changed meanwhile (source files did not:
            # the objects stage checks each file's sha256 against its plan when it reads it).
            survey = survey_run(manifest, out, every, ordered, survey.planned, base=base, **options)
            record = apply_survey(survey, out)
            try:
                with _backend(backend, scheduler):
                    for stage in ordered:
                        _run_stage(stage, survey, record, n_jobs, retry_failed, progress, debug)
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


def _run_stage(
    stage: Stage, survey: Survey, record: Record, jobs: int, retry_failed: bool, progress: bool, debug: bool
) -> None:
    """Run the shards of `stage` that are not on disk, whose inputs changed, or (with `retry_failed`)
    that hold failed items, on `jobs` workers; then print the stage's summary line."""
    items = {w.key: w for w in survey.planned[stage.name]}
    groups = survey.groups[stage.name]
    _check_inputs_finished(stage, survey, record)
    reads_of, digests, hashes = item_inputs(stage, items, record, record.manifest)
    locations = {dep: {k: s["path"] for k, s in record.item_locations(dep).items()} for dep in stage.inputs}
    pending, changed = _pending_shards(stage, groups, digests, record, retry_failed)
    tasks = [
        _shard_task(
            stage, index, groups[index], items, reads_of, digests, hashes, locations, record, progress
        )
        for index in sorted(pending)
    ]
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
            n_ok, n_failed, n_skipped = _run_tasks(stage, tasks, groups, record, jobs, bar, board, debug)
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


def _check_inputs_finished(stage: Stage, survey: Survey, record: Record) -> None:
    """Refuse `stage` (ManifestError) while a stage it reads has a planned shard not on disk."""
    for dep in stage.inputs:
        done = record.stage_entries(dep)
        missing = [
            i
            for i, g in enumerate(survey.groups[dep])
            if g and not shard_on_disk(record.directory, done.get(i))
        ]
        if missing:
            raise ManifestError(
                f"stage {stage.name!r} reads {dep!r}, which has {len(missing)} unfinished shard(s); "
                f"run {dep!r} first"
            )


def _pending_shards(
    stage: Stage, groups: list[list[str]], digests: dict[str, str], record: Record, retry_failed: bool
) -> tuple[set[int], int]:
    """Indices of the shards of `stage` to (re)do, and how many of them are redone because their
    inputs changed (their recorded digest is not that of `digests`, the items' input digests)."""
    entries = record.stage_entries(stage.name)
    pending, changed = set(), 0
    for index, group in enumerate(groups):
        if not group:
            continue
        entry = entries.get(index)
        if not shard_on_disk(record.directory, entry):
            pending.add(index)
        elif entry.get("inputs_digest") != shard_digest(group, digests):
            pending.add(index)  # its inputs changed: by --update, or by shards redone in this run
            changed += 1
    if retry_failed:
        pending |= {f["shard"] for f in record.stage_failed(stage.name)}
    return pending, changed


def _shard_task(
    stage: Stage,
    index: int,
    group: list[str],
    items: dict[str, WorkItem],
    reads_of: dict[str, dict[str, list[str]]],
    digests: dict[str, str],
    hashes: dict[str, dict[str, str]],
    locations: dict[str, dict[str, str]],
    record: Record,
    progress: bool,
) -> ShardTask:
    """The task of shard `index` (item keys `group`), with the locations and content hashes of only
    the input items its reads name."""
    reads = tuple(reads_of[k] for k in group)
    needed = {
        dep: sorted({k for r in reads for k in r.get(dep, ())} & set(locations[dep])) for dep in stage.inputs
    }
    return ShardTask(
        stage=stage.name,
        index=index,
        items=tuple(items[k] for k in group),
        reads=reads,
        digests=tuple(digests[k] for k in group),
        directory=str(record.directory),
        manifest=record.manifest,
        locations={dep: {k: locations[dep][k] for k in keys} for dep, keys in needed.items()},
        input_hashes={dep: {k: hashes[dep][k] for k in keys} for dep, keys in needed.items()},
        progress=progress,
    )


def _run_tasks(
    stage: Stage,
    tasks: list[ShardTask],
    groups: list[list[str]],
    record: Record,
    jobs: int,
    bar: tqdm,
    board: StageProgress | None,
    debug: bool,
) -> tuple[int, int, int]:
    """Run `tasks` on `jobs` workers, committing each shard as it finishes (in any order), logging
    its failures' tracebacks (`_log_tracebacks`) and moving the bar by its items; the items ok,
    failed and skipped over those shards."""
    n_ok = n_failed = n_skipped = 0
    with warnings.catch_warnings():
        # loky restarts a worker whose memory grew by 300 MB since its first task (its guard against
        # leaks), which a worker reused across stages does as soon as a later stage imports Open3D,
        # MuJoCo or torch; the worker stops only after sending its result, so nothing is lost and
        # its warning ("A worker stopped while some jobs were given to the executor") is noise.
        warnings.filterwarnings("ignore", message="A worker stopped while some jobs", category=UserWarning)
        results = joblib.Parallel(n_jobs=jobs, return_as="generator_unordered")(
            joblib.delayed(run_shard)(t) for t in tasks
        )
        for result in results:
            _commit_shard(record, result)
            _log_tracebacks(record.directory, stage.name, result["tracebacks"], debug)
            n_ok += len(result["entry"]["items"])
            n_failed += len(result["failed"])
            n_skipped += len(result["entry"].get("skipped", {}))
            n_done = len(groups[result["entry"]["index"]])
            if board:
                board.shard_done(stage.name, result["entry"]["index"], n_done)
            else:
                bar.update(n_done)
    return n_ok, n_failed, n_skipped


def _log_tracebacks(directory: Path, stage: str, tracebacks: dict[str, str], debug: bool) -> None:
    """Append each failed item's traceback to DIR/failures.log (the record keeps one line per
    failure, which names that file) and, under `--debug`, print it on the terminal too."""
    if not tracebacks:
        return
    when = time.strftime("%Y-%m-%d %H:%M:%S")
    text = "".join(f"=== {when} {stage} {key}\n{trace}\n" for key, trace in sorted(tracebacks.items()))
    if debug:
        tqdm.write(text, file=sys.stderr)
    try:
        with open(directory / FAILURE_LOG, "a") as fh:
            fh.write(text)
    except OSError as exc:
        raise storage_error(exc, directory / FAILURE_LOG) from None


def _commit_shard(record: Record, result: dict[str, Any]) -> None:
    """Rename a worker's shard (`run_shard`'s result) into the dataset, then list it in the record."""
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
