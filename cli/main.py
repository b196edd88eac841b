"""The `datagen` command line: argument parsing and printing only; the work is in the library."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from datagen.errors import DatagenError


def _add_run_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, type=Path, help="dataset directory")
    p.add_argument("--stages", default="", help="comma-separated subset of stages to run (default: all)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (joblib loky); -1 = all cores")
    p.add_argument("--backend", choices=["local", "dask"], default="local")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address for --backend dask")
    p.add_argument("--retry-failed", action="store_true", help="redo the shards that hold failed items")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def _run(manifest: dict, args: argparse.Namespace) -> int:
    from datagen.runner import run

    record = run(
        manifest,
        args.out,
        stages=[s for s in args.stages.split(",") if s],
        jobs=args.jobs,
        backend=args.backend,
        scheduler=args.scheduler,
        retry_failed=args.retry_failed,
        progress=not args.no_progress,
    )
    if record.failed:
        print(f"{len(record.failed)} item(s) failed (see {record.path}):", file=sys.stderr)
        for f in record.failed[:20]:
            print(f"  {f['stage']} {f['key']}: {f['reason'][:300]}", file=sys.stderr)
        if len(record.failed) > 20:
            print(f"  ... and {len(record.failed) - 20} more", file=sys.stderr)
        print("rerun with --retry-failed to retry them", file=sys.stderr)
        return 1
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from datagen.manifest import load_manifest

    return _run(load_manifest(args.manifest), args)


def cmd_regenerate(args: argparse.Namespace) -> int:
    from datagen.record import Record

    return _run(Record.load(args.record).manifest, args)


def cmd_status(args: argparse.Namespace) -> int:
    from datagen.status import dataset_status

    print(dataset_status(args.dir))
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    from datagen.verify import verify_dataset

    checked, problems = verify_dataset(args.dir)
    for problem in problems:
        print(problem)
    if problems:
        print(f"verify: {len(problems)} problem(s) in {checked} shard(s)")
        return 1
    print(f"verify: {checked} shard(s) intact")
    return 0


def cmd_stats(args: argparse.Namespace) -> int:
    from datagen.stats import dataset_stats

    print(dataset_stats(args.dir))
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from datagen.bench import run_bench

    print(run_bench(args.stage, directory=args.dir))
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    from datagen.show import show

    for path in show(args.dir, args.out, objects=args.objects, scenes=args.scenes):
        print(path)
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from datagen.show import export_glb

    print(export_glb(args.dir, args.scene, args.glb))
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from datagen.cpn import require_torch

    require_torch()
    from datagen.cpn.train import train

    train(
        args.dataset,
        args.out,
        args.config,
        resume=args.resume,
        finetune=args.finetune,
        device=args.device,
        progress=not args.no_progress,
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="datagen", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("run", help="run a manifest's stages whose outputs are missing (resumable)")
    p.add_argument("manifest", type=Path)
    _add_run_options(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("regenerate", help="rebuild a dataset from its record (DIR/dataset.json)")
    p.add_argument("record", type=Path)
    _add_run_options(p)
    p.set_defaults(func=cmd_regenerate)

    for name, func, text in [
        ("status", cmd_status, "shards done and missing per stage, failed items"),
        ("verify", cmd_verify, "check every shard against the record's hashes and its schema"),
        ("stats", cmd_stats, "counts and distributions of a dataset"),
    ]:
        p = sub.add_parser(name, help=text)
        p.add_argument("dir", type=Path)
        p.set_defaults(func=func)

    p = sub.add_parser(
        "show", help="PNG previews: objects with their pairs, scenes with depth, TSDF and pairs"
    )
    p.add_argument("dir", type=Path)
    p.add_argument("--out", type=Path, required=True, help="folder for the PNGs")
    p.add_argument("--objects", type=int, default=4)
    p.add_argument("--scenes", type=int, default=2)
    p.set_defaults(func=cmd_show)

    p = sub.add_parser("export", help="write a scene with its pairs as .glb for any 3D viewer")
    p.add_argument("dir", type=Path)
    p.add_argument("scene", help="scene id, e.g. scene_000000")
    p.add_argument("--glb", type=Path, required=True)
    p.set_defaults(func=cmd_export)

    p = sub.add_parser(
        "train", help="train the contact point network on a dataset's samples (resumable; torchrun for many)"
    )
    p.add_argument("dataset", type=Path, help="dataset directory (its samples and splits)")
    p.add_argument("--out", required=True, type=Path, help="run directory (checkpoints, metrics)")
    p.add_argument("--config", type=Path, default=None, help="training config TOML (schemas/train.v1.json)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out exactly")
    p.add_argument("--finetune", action="store_true", help="start from --out's weights on this dataset")
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    p.add_argument("--no-progress", action="store_true", help="quiet: no progress bars or epoch lines")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("bench", help="per-stage throughput on this machine")
    p.add_argument("stage", choices=["objects", "analyze", "validate", "scenes", "loader", "train"])
    p.add_argument("--dir", default="data/quickstart", help="dataset for `bench loader` and `bench train`")
    p.set_defaults(func=cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except DatagenError as exc:
        print(f"datagen: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("datagen: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
