"""`datagen stats`: summaries of a dataset's shards, one section per stage that has run."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from datagen.record import Record
from datagen.shards import Item, ShardReader
from datagen.stages import STAGE_NAMES, get_stage


def iter_items(record: Record, stage_name: str) -> Iterator[tuple[str, Item]]:
    """Every (key, item) a stage wrote, shard by shard."""
    stage = get_stage(stage_name)
    for entry in sorted(record.stage_shards(stage_name), key=lambda e: e["index"]):
        with ShardReader(record.directory / entry["path"], stage.schema, stage.schema_version) as shard:
            yield from shard


def histogram(values: np.ndarray, bins: np.ndarray, unit: str = "", scale: float = 1.0) -> list[str]:
    """Text histogram, one line per bin, bar length proportional to the count."""
    counts, edges = np.histogram(values, bins=bins)
    top = max(int(counts.max()), 1) if len(counts) else 1
    return [
        f"  [{lo * scale:7.3g}, {hi * scale:7.3g}) {unit:2s} {c:8d} {'#' * int(round(40 * c / top))}"
        for lo, hi, c in zip(edges[:-1], edges[1:], counts, strict=True)
    ]


def objects_stats(record: Record) -> list[str]:
    per_set: Counter[str] = Counter()
    per_family: Counter[str] = Counter()
    extents, masses, vertices = [], [], []
    for _, item in iter_items(record, "objects"):
        attrs = item["attrs"]
        per_set[attrs["set"]] += 1
        per_family[attrs["family"] or "(mesh)"] += 1
        extents.append(np.asarray(attrs["extents"], dtype=float))
        masses.append(attrs["mass"])
        vertices.append(len(item["datasets"]["vertices"]))
    failed = Counter(f["key"].split(".", 1)[0] for f in record.stage_failed("objects"))
    lines = [f"objects: {sum(per_set.values())} ok, {sum(failed.values())} failed"]
    lines += [
        f"  set {name:20s} {n:6d} ok {failed.get(name, 0):6d} failed" for name, n in sorted(per_set.items())
    ]
    lines += [f"  family {name:17s} {n:6d}" for name, n in sorted(per_family.items())]
    if extents:
        ext = np.array(extents)
        for i, label in enumerate(("smallest", "middle", "largest")):
            q = np.percentile(ext[:, i], [0, 50, 100]) * 1000
            lines.append(f"  {label:8s} extent mm: min {q[0]:6.1f}  median {q[1]:6.1f}  max {q[2]:6.1f}")
        lines.append("  middle extent (the span a gripper closes over):")
        lines += histogram(ext[:, 1], np.linspace(0, max(0.25, ext[:, 1].max()), 11), "mm", 1000)
        lines.append(
            f"  mass g: min {min(masses) * 1000:.1f}  median {np.median(masses) * 1000:.1f}  "
            f"max {max(masses) * 1000:.1f}"
        )
        lines.append(f"  analysis-mesh vertices: median {int(np.median(vertices))}  max {max(vertices)}")
    return lines


STATS: dict[str, Callable[[Record], list[str]]] = {"objects": objects_stats}


def dataset_stats(directory: Path) -> str:
    record = Record.load(directory)
    lines = [f"dataset {record.manifest['dataset']['name']} ({record.directory})"]
    for name in STAGE_NAMES:
        if name in STATS and record.stage_shards(name):
            lines += STATS[name](record)
    return "\n".join(lines)
