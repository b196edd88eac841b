"""`datagen status`: per stage, shards finished and missing, items done and failed, and whether the
inputs changed since the record (cheap: no shard is read; source files are hashed as a run plans).

A stage is complete when every shard of its plan is on disk with the size the record gives it;
`datagen verify` checks their content.
"""

from __future__ import annotations

from pathlib import Path

from datagen.pipeline.plan import assign
from datagen.pipeline.record import Record, one_line
from datagen.pipeline.registry import get_stage
from datagen.pipeline.survey import as_recorded, plan_changes, plan_stages
from datagen.pipeline.verify import check_shard, repair_command

MAX_LISTED = 20  # failed or skipped items listed by name; `datagen ls` lists every one
MAX_CHANGES = 5  # changed inputs named; a run lists them all


def dataset_status(directory: Path) -> str:
    """Per stage: complete or not, shards and items; damaged shards; failed and skipped items with reasons."""
    record = Record.load(directory)
    stages = [get_stage(s) for s in record.manifest["dataset"]["stages"]]
    lines = [f"dataset {record.manifest['dataset']['name']} at {record.directory}"]
    problems = []
    # what a run would plan now
    fresh = as_recorded(plan_stages(record.manifest, stages), record.plan, stages)
    for stage in stages:
        groups = record.plan.get(stage.name, {}).get("shards")
        if groups is None:  # a stage not started yet (or a format-1 record): its plan as it would be now
            keys = [w.key for w in fresh[stage.name]]
            groups = assign(keys, None, stage.params(record.manifest)["shard_size"])
        indices = [i for i, g in enumerate(groups) if g]
        entries = record.stage_entries(stage.name)
        done = []
        for index in indices:
            entry = entries.get(index)
            found = check_shard(record.directory, entry, deep=False) if entry else []
            problems += found
            if entry is not None and not found:
                done.append(entry)
        n_items = sum(len(s["items"]) for s in done)
        n_failed = len(record.stage_failed(stage.name))
        n_skipped = sum(len(s.get("skipped", {})) for s in done)
        state = "complete" if len(done) == len(indices) else "incomplete"
        lines.append(
            f"  {stage.name:10s} {state:10s} shards {len(done)}/{len(indices)}  items ok {n_items}, "
            f"failed {n_failed}, skipped {n_skipped}, planned {sum(len(g) for g in groups)}"
        )
    changed = [
        line
        for stage in stages
        for line in plan_changes(
            stage, {w.key: w for w in fresh[stage.name]}, record.plan.get(stage.name, {})
        )
    ]
    if changed:
        listed = "; ".join(changed[:MAX_CHANGES]) + (
            f"; ... and {len(changed) - MAX_CHANGES} more" if len(changed) > MAX_CHANGES else ""
        )
        lines.append(
            f"  the inputs changed since this record ({listed}): a run of its manifest refuses them, "
            f"`datagen run MANIFEST --out {record.directory} --update` redoes what depends on them"
        )
    lines += [f"  {p}" for p in problems]
    if problems:
        lines.append(f"  to redo them: {repair_command(record.directory)}")
    failed = [(f["stage"], f["key"], f["reason"]) for f in record.failed]
    skipped = [
        (entry["stage"], key, reason)
        for entry in record.shards
        for key, reason in sorted(entry.get("skipped", {}).items())
    ]
    for name, rows in (("failed", failed), ("skipped", skipped)):
        if rows:
            lines.append(f"{name} items ({len(rows)}):")
            lines += [f"  {stage} {key}: {one_line(reason)}" for stage, key, reason in rows[:MAX_LISTED]]
            if len(rows) > MAX_LISTED:
                more = len(rows) - MAX_LISTED
                lines.append(f"  ... and {more} more: `datagen ls {record.directory} STAGE` lists them all")
    if failed:
        lines.append("fix what the reasons name and rerun with --retry-failed to redo those shards")
    return "\n".join(lines)
