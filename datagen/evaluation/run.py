"""`datagen evaluate`: an evaluation manifest through the job runner, then its report.

Resumable, deterministic and Dask-capable like any dataset (`datagen.runner.run`): the record is
EVAL_DIR/dataset.json. With ``evaluation.objects_from = DIR`` the objects shards of DIR are listed
in the evaluation's record by absolute path, with their hashes (so `datagen verify` checks them
too), and the objects stage has nothing left to build.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from datagen.record import Record
from datagen.runner import run


def link_objects(manifest: dict[str, Any], out: Path) -> None:
    """List the finished objects shards of ``evaluate.objects_from`` in the record at `out`."""
    source = manifest["evaluate"]["objects_from"]
    if not source:
        return
    foreign = Record.load(Path(source))
    record = Record.open(out, manifest)
    done = {s["index"] for s in record.stage_shards("objects")}
    for entry in foreign.stage_shards("objects"):
        path = (foreign.directory / entry["path"]).resolve()
        if entry["index"] in done or not path.exists():
            continue
        failed = [f for f in foreign.stage_failed("objects") if f["shard"] == entry["index"]]
        record.finish_shard({**entry, "path": str(path)}, failed)


def run_evaluation(
    manifest: dict[str, Any],
    out: Path,
    *,
    jobs: int = 1,
    backend: str = "local",
    scheduler: str | None = None,
    retry_failed: bool = False,
    progress: bool = True,
) -> Record:
    """Run the resolved evaluation `manifest` (`datagen.evaluation.manifest.load_evaluation`) into
    `out`; return its record."""
    out = Path(out)
    link_objects(manifest, out)
    return run(
        manifest,
        out,
        jobs=jobs,
        backend=backend,
        scheduler=scheduler,
        retry_failed=retry_failed,
        progress=progress,
    )
