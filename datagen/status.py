"""`datagen status`: per stage, shards finished and missing, items done and failed."""

from __future__ import annotations

from pathlib import Path

from datagen.record import Record
from datagen.runner import plan_stages, shard_groups
from datagen.stages import get_stage


def dataset_status(directory: Path) -> str:
    record = Record.load(directory)
    stages = [get_stage(s) for s in record.manifest["dataset"]["stages"]]
    planned = plan_stages(record.manifest, stages)
    lines = [f"dataset {record.manifest['dataset']['name']} at {record.directory}"]
    for stage in stages:
        n_shards = len(shard_groups(planned[stage.name], stage.params(record.manifest)["shard_size"]))
        done = [s for s in record.stage_shards(stage.name) if (record.directory / s["path"]).exists()]
        n_items = sum(len(s["items"]) for s in done)
        n_failed = len(record.stage_failed(stage.name))
        n_skipped = sum(len(s.get("skipped", {})) for s in done)
        state = "complete" if len(done) == n_shards else "incomplete"
        lines.append(
            f"  {stage.name:10s} {state:10s} shards {len(done)}/{n_shards}  items ok {n_items}, "
            f"failed {n_failed}, skipped {n_skipped}, planned {len(planned[stage.name])}"
        )
    return "\n".join(lines)
