"""The job runner: stages as shards of work items, run in parallel through joblib, resumable.

The coordinator (this process) plans every stage, skips shards the record lists as finished,
sends the rest to workers (joblib's process backend locally, or a Dask cluster), and writes the
record after each finished shard. Workers write their own shard files; they never touch the
record. Interrupting at any moment loses at most the shards in flight: the next run deletes
their temporary files and redoes them, with the same content, because every item draws from
its own generator.
"""

from __future__ import annotations

import json
import time
import traceback
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import joblib
from tqdm import tqdm

import datagen
from datagen.errors import ItemError, ManifestError, SkippedItem
from datagen.manifest import canonical_json, manifest_hash
from datagen.record import Record
from datagen.seeding import item_rng
from datagen.shards import Item, content_hash, file_sha256, remove_temporaries, write_shard
from datagen.stage import Inputs, ItemContext, Stage, WorkItem


@dataclass(frozen=True)
class ShardTask:
    """Everything a worker needs to produce one shard; picklable."""

    stage: str
    index: int
    items: tuple[WorkItem, ...]
    directory: str
    manifest: dict[str, Any]
    locations: dict[str, dict[str, str]]
    input_hashes: tuple[str, ...]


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
    try:
        for work in task.items:
            ctx = ItemContext(
                params=params, manifest=manifest, rng=item_rng(seed, stage.name, work.key), inputs=inputs
            )
            try:
                items[work.key] = stage.process(work, ctx)
            except SkippedItem as exc:
                skipped[work.key] = str(exc)
            except ItemError as exc:
                failed.append({"stage": stage.name, "key": work.key, "shard": task.index, "reason": str(exc)})
            except Exception as exc:  # a bug or a library failure: keep the run going, keep the evidence
                reason = f"{type(exc).__name__}: {exc} [{traceback.format_exc(limit=-3).strip()}]"
                failed.append({"stage": stage.name, "key": work.key, "shard": task.index, "reason": reason})
    finally:
        inputs.close()
    rel = shard_path(stage, task.index)
    attrs = {
        "schema": stage.schema,
        "schema_version": stage.schema_version,
        "stage": stage.name,
        "datagen_version": datagen.__version__,
        "manifest_hash": manifest_hash(manifest),
        "seed": seed,
        "input_content_hashes": json.dumps(sorted(task.input_hashes)),
        "params": canonical_json(params),
        **stage.shard_attrs(manifest),
    }
    path = write_shard(
        directory / rel,
        group=stage.group,
        items=items,
        attrs=attrs,
        compression=stage.shard_compression(manifest),
    )
    entry = {
        "stage": stage.name,
        "index": task.index,
        "path": rel,
        "items": sorted(items),
        "sha256": file_sha256(path),
        "content_hash": content_hash(path),
        "seconds": round(time.perf_counter() - started, 3),
    }
    if skipped:
        entry["skipped"] = skipped
    return {"entry": entry, "failed": failed}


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


def shard_groups(items: list[WorkItem], size: int) -> list[tuple[WorkItem, ...]]:
    return [tuple(items[i : i + size]) for i in range(0, len(items), size)]


@contextmanager
def _backend(backend: str, scheduler: str | None) -> Iterator[None]:
    if backend == "local":
        yield
        return
    if backend != "dask":
        raise ValueError(f"unknown backend {backend!r} (local or dask)")
    try:
        from dask.distributed import Client
    except ImportError as exc:
        raise RuntimeError("the dask backend needs `pip install datagen[cluster]`") from exc
    if not scheduler:
        raise ValueError("--backend dask needs --scheduler ADDRESS (e.g. tcp://10.0.0.1:8786)")
    with Client(scheduler), joblib.parallel_config(backend="dask"):
        yield


def run(
    manifest: dict[str, Any],
    out: Path,
    *,
    stages: Iterable[str] | None = None,
    jobs: int = 1,
    backend: str = "local",
    scheduler: str | None = None,
    retry_failed: bool = False,
    progress: bool = True,
) -> Record:
    """Run the manifest's stages (or the named subset) into `out`; return the final record."""
    from datagen.stages import get_stage

    out = Path(out)
    wanted = list(stages) if stages else list(manifest["dataset"]["stages"])
    unknown = [s for s in wanted if s not in manifest["dataset"]["stages"]]
    if unknown:
        raise ManifestError(f"stage(s) {unknown} are not in this manifest's dataset.stages")
    # Plan first: a bad object set is refused before the dataset directory is touched.
    planned = plan_stages(manifest, [get_stage(s) for s in manifest["dataset"]["stages"]])
    ordered = [get_stage(s) for s in manifest["dataset"]["stages"] if s in wanted]
    record = Record.open(out, manifest)
    remove_temporaries(out)
    for stage in ordered:
        if stage.record_extra is not None:
            record.extra.update(stage.record_extra(manifest, planned[stage.name]))
    record.save()
    with _backend(backend, scheduler):
        for stage in ordered:
            _run_stage(stage, planned, record, jobs, retry_failed, progress)
    return record


def _unfinished_shards(stage: Stage, items: list[WorkItem], record: Record) -> list[int]:
    done = {s["index"]: s for s in record.stage_shards(stage.name)}
    n_shards = len(shard_groups(items, stage.params(record.manifest)["shard_size"]))
    return [i for i in range(n_shards) if i not in done or not (record.directory / done[i]["path"]).exists()]


def _run_stage(
    stage: Stage,
    planned: dict[str, list[WorkItem]],
    record: Record,
    jobs: int,
    retry_failed: bool,
    progress: bool,
) -> None:
    from datagen.stages import get_stage

    items = planned[stage.name]
    for dep in stage.inputs:
        missing = _unfinished_shards(get_stage(dep), planned[dep], record)
        if missing:
            raise ManifestError(
                f"stage {stage.name!r} reads {dep!r}, which has {len(missing)} unfinished shard(s); "
                f"run {dep!r} first"
            )
    groups = shard_groups(items, stage.params(record.manifest)["shard_size"])
    pending = set(_unfinished_shards(stage, items, record))
    if retry_failed:
        pending |= {f["shard"] for f in record.stage_failed(stage.name)}
    pending = sorted(pending)
    locations = {dep: {k: s["path"] for k, s in record.item_locations(dep).items()} for dep in stage.inputs}
    hashes = {
        dep: {k: s["content_hash"] for k, s in record.item_locations(dep).items()} for dep in stage.inputs
    }
    tasks = []
    for index in pending:
        group = groups[index]
        if stage.keyed_inputs:
            input_hashes = {hashes[dep][w.key] for dep in stage.inputs for w in group if w.key in hashes[dep]}
            needed = {
                dep: {w.key: locations[dep][w.key] for w in group if w.key in locations[dep]}
                for dep in stage.inputs
            }
        else:  # any item may read any input item
            input_hashes = {h for dep in stage.inputs for h in hashes[dep].values()}
            needed = locations
        tasks.append(
            ShardTask(
                stage=stage.name,
                index=index,
                items=group,
                directory=str(record.directory),
                manifest=record.manifest,
                locations=needed,
                input_hashes=tuple(sorted(input_hashes)),
            )
        )
    skipped = len(items) - sum(len(groups[i]) for i in pending)
    started = time.perf_counter()
    n_ok = n_failed = n_skipped = 0
    bar = tqdm(
        total=len(items), initial=skipped, desc=stage.name, unit="item", disable=not progress, leave=True
    )
    try:
        if tasks:
            results = joblib.Parallel(n_jobs=jobs, return_as="generator_unordered")(
                joblib.delayed(run_shard)(t) for t in tasks
            )
            for result in results:
                record.finish_shard(result["entry"], result["failed"])
                n_ok += len(result["entry"]["items"])
                n_failed += len(result["failed"])
                n_skipped += len(result["entry"].get("skipped", {}))
                bar.update(len(groups[result["entry"]["index"]]))
    finally:
        bar.close()
    seconds = time.perf_counter() - started
    rate = (n_ok + n_failed + n_skipped) / seconds if seconds > 0 and tasks else 0.0
    total_failed = len(record.stage_failed(stage.name))
    print(
        f"{stage.name}: {len(items)} items in {len(groups)} shards; ran {len(tasks)} shards "
        f"({n_ok} ok, {n_failed} failed, {n_skipped} skipped) in {seconds:.1f} s ({rate:.2f} items/s); "
        f"{skipped} items already done; {total_failed} failed in total",
        flush=True,
    )
