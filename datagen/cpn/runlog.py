"""What a training run writes to RUN_DIR besides its checkpoints: run.json, the JSONL logs,
TensorBoard events (when `tensorboard` is installed), and what it says on the terminal: the start
banner, a line per epoch and the end summary."""

from __future__ import annotations

import json
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

import datagen
from datagen.cpn.model import CPN
from datagen.cpn.transform import InputTransform
from datagen.pipeline.atomic import write_text_atomic
from datagen.pipeline.record import Record


def truncate_log(path: Path, step: int) -> None:
    """Drop lines of a JSONL log written after `step` (by a run stopped after its last checkpoint)."""
    if path.exists():
        lines = [line for line in path.read_text().splitlines() if json.loads(line)["step"] <= step]
        write_text_atomic(path, "".join(line + "\n" for line in lines))


def append_line(path: Path, entry: dict[str, Any]) -> None:
    with open(path, "a") as fh:
        fh.write(json.dumps(entry) + "\n")


def tensorboard(run_dir: Path) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard not installed: metrics.jsonl only
        return None
    return SummaryWriter(str(run_dir / "tb"))


def device_name(dev: torch.device) -> str:
    """'cpu', or the GPU's name (e.g. 'NVIDIA H100 80GB HBM3')."""
    return str(dev) if dev.type == "cpu" else torch.cuda.get_device_name(dev)


def start_banner(
    session: Any, at: Any, resumed: bool, finetune: bool, splits: dict[str, int], epoch_steps: int
) -> str:
    """What a training session is about to do (`datagen.cpn.train._Session` `session`, starting at
    position `at`): device, dataset and its hash, parameters, samples per split, steps per epoch,
    checkpoints, and where it starts from."""
    config, t = session.config, session.config["train"]
    run_dir, last = session.run_dir, session.run_dir / "last.pt"
    n_parameters = sum(p.numel() for p in session.model.parameters())
    processes = f", {session.procs.world} processes" if session.procs.world > 1 else ""
    every = [f"every {t['checkpoint_minutes']:g} min (checkpoint_minutes)"] if t["checkpoint_minutes"] else []
    steps = t["checkpoint_every"]
    every += [f"every {steps} step{'s' if steps > 1 else ''}"] if steps else []
    if finetune:
        start = f"fine-tuning the weights of {last} (step {at.step}) with a fresh optimiser, from epoch 1"
    elif resumed and at.epoch >= t["epochs"]:
        start = f"the run is finished at epoch {at.epoch}, step {at.step} ({last})"
    elif resumed:
        done = f"{at.epoch_step} of its {epoch_steps} steps done" if at.epoch_step else "at its start"
        start = f"resuming from epoch {at.epoch + 1}, step {at.step} ({done}; {last})"
    else:
        start = f"starting from scratch (seed {t['seed']})"
    return "\n".join(
        [
            f"train: CPN ({n_parameters:,} parameters) on {device_name(session.dev)}{processes} "
            f"into {run_dir}",
            f"  dataset {session.dataset} (samples hash {session.data_hash[:16]}): "
            + ", ".join(f"{n} {split}" for split, n in splits.items())
            + " samples",
            f"  {t['epochs']} epochs of {epoch_steps} steps, {t['batch_volumes']} volumes x "
            f"{t['pairs_per_volume']} pairs per step",
            f"  Adam lr {t['lr']:g} (x {t['lr_gamma']:g} per epoch), "
            f"weight decay {t['weight_decay']:g}; deterministic {'on' if t['deterministic'] else 'off'}; "
            f"augmentation {'on' if config['augment']['enabled'] else 'off'} "
            f"(every key: {run_dir / 'run.json'})",
            f"  last.pt at each epoch's end{''.join(', ' + e for e in every)}; best.pt by validation AP",
            f"  {start}",
        ]
    )


def end_summary(run_dir: Path, dataset: Path, *, stopped: bool) -> str:
    """The session's last words: the best validation AP so far and its epoch, where best.pt is,
    and the commands to try next (from RUN_DIR/metrics.jsonl)."""
    path = run_dir / "metrics.jsonl"
    epochs = [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []
    scored = [e for e in epochs if e["val"] and e["val"]["ap"] is not None]
    lines = [f"train: {'stopped' if stopped else 'done'} after {len(epochs)} epoch(s) in {run_dir}"]
    if scored:
        best = max(scored, key=lambda e: e["val"]["ap"])
        ap, epoch = best["val"]["ap"], best["epoch"]
        lines.append(f"  best validation AP {ap:.3f} at epoch {epoch}: {run_dir / 'best.pt'}")
    else:
        lines.append("  no validation AP yet (no epoch finished, or no val pairs of both labels)")
    lines.append("next:")
    if stopped:
        lines.append(f"  datagen train {dataset} --out {run_dir} --resume     go on exactly where it stopped")
    if scored:
        lines.append(
            f"  datagen evaluate EVAL_MANIFEST --out EVAL_DIR --scorer cpn:{run_dir / 'best.pt'}     "
            "held-out scenes scored by it (e.g. manifests/eval-quickstart.toml)"
        )
    lines.append(f"  cat {run_dir / 'metrics.jsonl'}     every epoch's losses, AP and rejection per pattern")
    return "\n".join(lines)


def write_run(
    run_dir: Path,
    config: dict[str, Any],
    dataset: Path,
    data_hash: str,
    dev: torch.device,
    processes: int,
    model: CPN,
    checkpoint: dict[str, Any] | None,
    finetune: bool,
    step: int,
) -> None:
    """RUN_DIR/run.json: the resolved config and dataset, and one entry per session (start, resume)."""
    path = run_dir / "run.json"
    run = json.loads(path.read_text()) if path.exists() else {"sessions": []}
    run.update(
        config=config,
        dataset=str(dataset.resolve()),
        dataset_hash=data_hash,
        # the learning curve's x (`datagen.evaluation.curve`), kept here in case the dataset moves
        train_scenes=len(Record.load(dataset).extra.get("splits", {}).get("train", [])),
        transform=InputTransform(**config["model"]).to_dict(),
        parameters=sum(p.numel() for p in model.parameters()),
    )
    run["sessions"].append(
        {
            "started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "kind": "finetune" if finetune else "resume" if checkpoint is not None else "start",
            "from_step": step,
            "from_dataset_hash": None if checkpoint is None else checkpoint["dataset_hash"],
            "device": device_name(dev),
            "processes": processes,
            "datagen": datagen.__version__,
            "torch": torch.__version__,
            "numpy": np.__version__,
        }
    )
    write_text_atomic(path, json.dumps(run, indent=1) + "\n")


def log_epoch(writer: Any, entry: dict[str, Any]) -> None:
    writer.add_scalar("train/epoch_loss", entry["train_loss"], entry["step"])
    if entry["val"]:
        for name in ("loss", "accuracy", "ap"):
            if entry["val"][name] is not None:
                writer.add_scalar(f"val/{name}", entry["val"][name], entry["step"])
        for pattern, rate in entry["val"]["rejection"].items():
            if rate is not None:
                writer.add_scalar(f"val/rejection_pattern{pattern}", rate, entry["step"])


def print_epoch(entry: dict[str, Any], progress: bool) -> None:
    if not progress:
        return
    val = entry["val"]
    text = f"epoch {entry['epoch']}: train loss {entry['train_loss']:.4f}"
    if val:
        ap = "n/a" if val["ap"] is None else f"{val['ap']:.3f}"
        rejection = ", ".join(
            f"{p} {'n/a' if r is None else f'{r:.2f}'}" for p, r in val["rejection"].items()
        )
        text += f"; val loss {val['loss']:.4f}, accuracy {val['accuracy']:.3f}, AP {ap}"
        text += f", rejected per pattern {rejection}"
    tqdm.write(text)
