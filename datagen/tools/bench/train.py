"""`datagen bench train`: CPN training and inference throughput at the full 128×128×96 volume.

Measured in one run, on the CPUs this process was given (`taskset` chooses them); each step also
in CPU time of this process (all its threads), which other work on a shared machine does not
inflate for one thread as it inflates wall time:
- data loading (the torch Dataset's item: read, pair draw, observed mask) per volume;
- the baseline step (float32, default memory format, one intra-op thread, the full-resolution
  level x7 computed whole: input transform, forward, backward, Adam with 512 pairs per volume),
  then each lever alone on top of it: x7 finished at the pairs only (`CPN.pair_logits`, as the
  trainer runs it), the levers of `datagen.cpn.speed` (channels-last 3D, bf16 autocast, both,
  oneDNN off: the fallback convolutions, to show what oneDNN gives; intra-op threads = the CPUs
  given; torch.compile) and a crop of the volume; each row with the model's forward and the raw Conv3d stack
  (the same convolutions on inputs of the same shapes, F.conv3d only) under the same lever;
- the chosen step (the config's defaults for this device, schemas/train.v1.json [speed]), on one
  thread too where it has several, and its `speed-up N.N×` over the baseline, per core too;
- the loss of one fixed batch under bf16 and channels-last against float32, next to the spread of
  the float32 loss over pair draws of the same volumes (the loss's own run-to-run noise);
- the scores of a crop against the whole volume, same weights and pairs;
- a DataLoader with 0 and 1 workers feeding the chosen step from `directory`, against the step alone;
- inference, and the paper's training (about 1,036 steps × 50 epochs of 24 volumes) at the rate.
On CUDA the paper's step itself (24 volumes × 512 pairs) in float32, bf16 autocast and compiled,
each row with its peak GPU memory.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from datagen.cpn.inference import volume_logits
from datagen.cpn.model import CPN, DIVISOR
from datagen.cpn.speed import CPU_DEFAULT, CUDA_DEFAULT, FLOAT32, StepSpeed, usable_cpus
from datagen.cpn.train import pair_loss
from datagen.cpn.transform import InputTransform

SHAPE = (128, 128, 96)
PAPER_VOLUMES = 1036 * 50 * 24  # steps per epoch × epochs × volumes per step
PAPER_BATCH = 24
ONE_THREAD = "the chosen step on 1 thread"  # the per-core row where the chosen step has several


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def _timed(fn: Callable[[], object], device: torch.device, repeat: int) -> float:
    """Seconds per call of `fn`, after one warm-up call."""
    fn()
    _sync(device)
    started = time.perf_counter()
    for _ in range(repeat):
        fn()
    _sync(device)
    return (time.perf_counter() - started) / repeat


def crop_shape(shape: tuple[int, int, int]) -> tuple[int, int, int]:
    """The bench's crop: the whole tray in x and y, the lower two thirds of z (a multiple of the
    network's divisor), which hold every contact pair of the clutter measured (20-object scenes of
    manifests/medium.toml reach z = 56 of 96 voxels); above them is free space."""
    return (*shape[:2], max(DIVISOR, shape[2] * 2 // 3 // DIVISOR * DIVISOR))


@dataclass
class _Batch:
    """A fixed random batch on the device: stored TSDF (float16), observed mask, pairs, labels."""

    tsdf: torch.Tensor
    observed: torch.Tensor
    p1: torch.Tensor
    p2: torch.Tensor
    label: torch.Tensor
    mask: torch.Tensor

    @classmethod
    def random(
        cls, batch: int, pairs: int, shape: tuple[int, ...], device: torch.device, seed: int
    ) -> _Batch:
        rng = np.random.default_rng(seed)
        high = torch.tensor(shape, dtype=torch.float32) - 1
        gen = torch.Generator().manual_seed(seed)
        return cls(
            tsdf=torch.from_numpy(rng.uniform(-1, 1, (batch, 1, *shape)).astype(np.float16)).to(device),
            observed=torch.from_numpy(rng.random((batch, 1, *shape)) > 0.3).to(device),
            p1=(torch.rand(batch, pairs, 3, generator=gen) * high).to(device),
            p2=(torch.rand(batch, pairs, 3, generator=gen) * high).to(device),
            label=torch.from_numpy(rng.random((batch, pairs)) < 0.5).to(device),
            mask=torch.ones(batch, pairs, dtype=torch.bool, device=device),
        )


@dataclass(frozen=True)
class _Lever:
    """One row of the table: the step's speed settings, oneDNN on or off, the volume's shape."""

    name: str
    speed: StepSpeed
    shape: tuple[int, int, int] = SHAPE
    onednn: bool = True
    whole_x7: bool = True  # the full-resolution level computed whole (CPN.finish), not at the pairs


class _WholeX7(torch.nn.Module):
    """The CPN's forward with x7 computed whole and sampled, the step as it ran before the level was
    finished at the pairs (the same numbers to rounding)."""

    def __init__(self, model: CPN) -> None:
        super().__init__()
        self.model = model

    def forward(self, tsdf: torch.Tensor, p1: torch.Tensor, p2: torch.Tensor) -> torch.Tensor:
        size = torch.tensor(tsdf.shape[2:], dtype=p1.dtype, device=p1.device)
        return self.model.pair_logits(self.model.finish(self.model.features(tsdf)), p1, p2, size)


@contextmanager
def _settings(lever: _Lever) -> Iterator[None]:
    """The process's intra-op threads and oneDNN switch for `lever`, restored afterwards."""
    threads, onednn = torch.get_num_threads(), torch.backends.mkldnn.enabled
    torch.set_num_threads(lever.speed.threads or usable_cpus())
    torch.backends.mkldnn.enabled = lever.onednn
    try:
        yield
    finally:
        torch.set_num_threads(threads)
        torch.backends.mkldnn.enabled = onednn


def _step(net: torch.nn.Module, model: CPN, speed: StepSpeed, b: _Batch, device: torch.device) -> Callable:
    """One training step (input transform, forward, loss, backward, Adam) on batch `b`."""
    transform = InputTransform()
    optimizer = torch.optim.Adam(model.parameters(), lr=5e-4, weight_decay=5e-4)

    def run() -> float:
        x = speed.input(transform(b.tsdf, b.observed))
        with speed.autocast(device):
            logits = net(x, b.p1, b.p2)
        loss = pair_loss(logits, b.label, b.mask, 0.4, 0.6)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        return float(loss.detach())

    return run


def _conv_stack(
    model: torch.nn.Module, speed: StepSpeed, x: torch.Tensor, p: torch.Tensor
) -> Callable[[], None]:
    """The model's Conv3d layers alone, each on a random input of the shape (and memory format) it
    sees in a forward, under the lever's autocast."""
    shapes: list[tuple[torch.nn.Conv3d, torch.Size]] = []
    hooks = [
        m.register_forward_hook(lambda m, inputs, out: shapes.append((m, inputs[0].shape)))
        for m in model.modules()
        if isinstance(m, torch.nn.Conv3d)
    ]
    with torch.no_grad():
        model(x, p, p)
    for h in hooks:
        h.remove()
    inputs = [(m, speed.input(torch.randn(shape, device=x.device))) for m, shape in shapes]

    def run() -> None:
        with torch.no_grad(), speed.autocast(x.device):
            for m, tensor in inputs:
                F.conv3d(tensor, m.weight, m.bias, m.stride, m.padding)

    return run


def _measure(lever: _Lever, batch: int, pairs: int, repeat: int, device: torch.device) -> dict[str, Any]:
    """Seconds per step, per forward and per raw Conv3d stack of `lever` (plus the compile's first
    step where it compiles), or the error where the lever fails here."""
    torch.manual_seed(0)
    model = CPN().to(device)
    b = _Batch.random(batch, pairs, lever.shape, device, seed=1)
    with _settings(lever):
        try:
            module = _WholeX7(model) if lever.whole_x7 else model
            net = lever.speed.prepare(module)
            if device.type == "cuda":
                torch.cuda.reset_peak_memory_stats(device)
            step = _step(net, model, lever.speed, b, device)
            started = time.perf_counter()
            step()
            _sync(device)
            first = time.perf_counter() - started
            cpu = time.process_time()
            step_s = _timed(step, device, repeat)
            cpu_s = (time.process_time() - cpu) / (repeat + 1)  # the warm-up call included
            peak = torch.cuda.max_memory_allocated(device) / 2**30 if device.type == "cuda" else None
        except Exception as exc:  # a lever that fails on this machine is a finding, not a crash
            return {"error": f"{type(exc).__name__}: {str(exc).splitlines()[0][:160]}"}
        x = lever.speed.input(InputTransform()(b.tsdf, b.observed))
        with torch.no_grad(), lever.speed.autocast(device):
            forward_s = _timed(lambda: net(x, b.p1, b.p2), device, repeat)
        raw_s = _timed(_conv_stack(module, lever.speed, x, b.p1), device, repeat)
    return {"step": step_s, "cpu": cpu_s, "first": first, "forward": forward_s, "raw": raw_s, "peak": peak}


def _row(name: str, m: dict[str, Any], batch: int, base: float | None, voxels: float = 1.0) -> str:
    if "error" in m:
        return f"  {name}: fails here ({m['error']})"
    ratio = "" if base is None else f", {batch / m['step'] / base:.2f}x baseline"
    first = f"; first step {m['first']:.0f} s (compiling)" if m["first"] > 3 * m["step"] + 5 else ""
    crop = f" ({voxels:.0%} of the voxels)" if voxels < 1 else ""
    memory = "" if m["peak"] is None else f", peak GPU memory {m['peak']:.1f} GiB"
    return (
        f"  {name}{crop}: {m['step'] / batch * 1e3:.0f} ms/volume, {batch / m['step']:.2f} volumes/s"
        f"{ratio} ({m['cpu'] / batch * 1e3:.0f} CPU-ms/volume) | forward {m['forward'] / batch * 1e3:.0f} "
        f"ms/volume, raw Conv3d stack "
        f"{m['raw'] / batch * 1e3:.0f} ms/volume ({m['raw'] / m['forward']:.0%} of it){memory}{first}"
    )


def bench_levers(kind: str, shape: tuple[int, int, int], cores: int, compile: bool) -> list[_Lever]:
    """The rows of the table on a device of `kind` ("cpu" or "cuda"): the baseline first, the
    chosen step (the config's defaults for the kind) last; `compile` False leaves compile out."""
    one = replace(FLOAT32, threads=1)
    crop = crop_shape(shape)
    levers = [
        _Lever("baseline step float32, default memory format, 1 thread, x7 whole", one, shape),
        _Lever("x7 finished at the pairs only", one, shape, whole_x7=False),
    ]
    if kind == "cuda":
        levers += [
            _Lever("bf16 autocast", replace(one, bf16=True), shape),
            _Lever("channels-last 3D + bf16", replace(one, bf16=True, channels_last=True), shape),
        ]
        if compile:
            levers.append(_Lever("bf16 + torch.compile", replace(one, bf16=True, compile=True), shape))
    else:
        levers += [
            _Lever("channels-last 3D", replace(one, channels_last=True), shape),
            _Lever("bf16 autocast", replace(one, bf16=True), shape),
            _Lever("channels-last 3D + bf16", replace(one, bf16=True, channels_last=True), shape),
            _Lever("oneDNN off (fallback Conv3d)", one, shape, onednn=False),
            _Lever(f"intra-op threads = {cores} (the cores given)", replace(one, threads=cores), shape),
        ]
        if compile:
            levers.append(_Lever("torch.compile", replace(one, compile=True), shape))
        name = f"crop {'x'.join(map(str, crop))}"
        levers.append(_Lever(name, one, crop))
        fast = replace(one, bf16=True, channels_last=True)
        levers.append(_Lever(f"{name} + channels-last 3D + bf16", fast, crop))
    chosen = CUDA_DEFAULT if kind == "cuda" else CPU_DEFAULT
    if kind == "cpu":  # what train.crop would add to the chosen step, per core
        levers.append(
            _Lever(f"{name} + the chosen step on 1 thread", replace(chosen, threads=1), crop, whole_x7=False)
        )
    if kind == "cpu" and (chosen.threads or cores) > 1:
        levers.append(_Lever(ONE_THREAD, replace(chosen, threads=1), shape, whole_x7=False))
    return [*levers, _Lever(f"chosen step ({_describe(chosen, cores)})", chosen, shape, whole_x7=False)]


def _loss_agreement(batch: int, pairs: int, shape: tuple[int, int, int], device: torch.device) -> str:
    """The fixed batch's loss (same initial weights) under bf16 and channels-last against float32,
    and the float32 loss's spread over four pair draws of the same volumes."""
    torch.manual_seed(0)
    model = CPN().to(device)
    transform = InputTransform()

    def loss(speed: StepSpeed, b: _Batch) -> float:
        speed.prepare(model)
        with torch.no_grad(), speed.autocast(device):
            logits = model(speed.input(transform(b.tsdf, b.observed)), b.p1, b.p2)
        model.to(memory_format=torch.contiguous_format)
        return float(pair_loss(logits, b.label, b.mask, 0.4, 0.6))

    fixed = _Batch.random(batch, pairs, shape, device, seed=1)
    reference = loss(FLOAT32, fixed)
    others = (_Batch.random(batch, pairs, shape, device, seed) for seed in range(2, 6))
    spread = float(np.std([loss(FLOAT32, replace(fixed, p1=o.p1, p2=o.p2, label=o.label)) for o in others]))
    parts = [
        f"{name} {abs(loss(speed, fixed) - reference) / reference:.1e}"
        for name, speed in (
            ("bf16", replace(FLOAT32, bf16=True)),
            ("channels-last", replace(FLOAT32, channels_last=True)),
            ("both", replace(FLOAT32, bf16=True, channels_last=True)),
        )
    ]
    return (
        f"  loss of one fixed batch ({batch} x {pairs} pairs, float32 {reference:.5f}), relative difference: "
        f"{', '.join(parts)}; the float32 loss over 4 other pair draws of the same volumes spreads "
        f"{spread / reference:.1e} (std)"
    )


def _crop_scores(shape: tuple[int, int, int], crop: tuple[int, int, int], device: torch.device) -> str:
    """The same weights' probabilities of the same pairs scored on the whole volume and on a crop
    holding them (untrained weights: a bound on what the crop changes, not on what it learns)."""
    torch.manual_seed(0)
    model = CPN().to(device).eval()
    b = _Batch.random(1, 256, shape, device, seed=7)
    corner = [(n - c) // 2 for n, c in zip(shape, crop, strict=True)]
    origin = torch.tensor(corner, dtype=torch.float32, device=device)
    inside = torch.rand(1, 256, 3, device=device) * (torch.tensor(crop, device=device) - 1)
    x = InputTransform()(b.tsdf, b.observed)
    window = x[(..., *(slice(int(o), int(o) + c) for o, c in zip(origin, crop, strict=True)))]
    with torch.no_grad():
        whole = torch.sigmoid(model(x, inside + origin, inside.flip(1) + origin))
        cut = torch.sigmoid(model(window, inside, inside.flip(1)))
    diff = (whole - cut).abs()
    return (
        f"  scores on the crop {'x'.join(map(str, crop))} against the whole volume (untrained weights, "
        f"256 pairs inside the crop): mean |dp| {float(diff.mean()):.3f}, max {float(diff.max()):.3f}; "
        f"every output voxel's receptive field spans the volume and GroupNorm's statistics are the "
        f"crop's, so a crop changes the scores: train.crop stays off ([]) until a trained network's "
        f"difference is measured"
    )


def _loading(directory: Path, pairs: int, repeat: int) -> tuple[float, Any] | None:
    """Seconds per item of the torch Dataset of `directory`'s samples and the dataset (None where
    it has none)."""
    from datagen.loaders import sample_index, torch_dataset

    if not (directory / "dataset.json").exists() or not sample_index(directory):
        return None
    dataset = torch_dataset(directory, split=None, num_pairs=pairs)
    n = min(len(dataset), 8)
    dataset[0]
    started = time.perf_counter()
    for _ in range(repeat):
        for i in range(n):
            dataset[i]
    return (time.perf_counter() - started) / (repeat * n), dataset


def _fed(dataset: Any, speed: StepSpeed, batch: int, steps: int, device: torch.device) -> str:
    """The chosen step fed by a DataLoader with 0 and 1 workers over the dataset's own volumes,
    against the same step on a batch already in memory."""
    from torch.utils.data import DataLoader

    torch.manual_seed(0)
    model = CPN().to(device)
    net = speed.prepare(model)
    transform = InputTransform()
    optimizer = torch.optim.Adam(model.parameters(), lr=5e-4)

    def train_on(items: Callable[[], Any]) -> float:
        started, done = time.perf_counter(), 0
        for item in items():
            x = speed.input(transform(item["tsdf"].to(device), item["observed"].to(device)))
            with speed.autocast(device):
                logits = net(x, item["p1_voxel"].to(device), item["p2_voxel"].to(device))
            loss = pair_loss(logits, item["label"].to(device), item["mask"].to(device), 0.4, 0.6)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            done += 1
            if done == steps:
                break
        return done * batch / (time.perf_counter() - started)

    order = [i % len(dataset) for i in range(batch * steps)]
    first = next(iter(DataLoader(dataset, batch_size=batch, sampler=order)))
    with _settings(_Lever("fed", speed)):
        train_on(lambda: [first])  # warm-up
        alone = train_on(lambda: [first] * steps)
        rates = {
            w: train_on(lambda w=w: DataLoader(dataset, batch_size=batch, sampler=order, num_workers=w))
            for w in (0, 1)
        }
    return (
        f"  the chosen step fed from the dataset ({batch} volumes x {steps} steps, its own volumes): "
        f"{alone:.2f} volumes/s on a batch in memory; DataLoader 0 workers {rates[0]:.2f}, 1 worker "
        f"{rates[1]:.2f} volumes/s (config speed.<device>.workers)"
    )


def bench(
    directory: str = "data/quickstart",
    batch: int | None = None,
    pairs: int = 512,
    repeat: int = 2,
    shape: tuple[int, int, int] = SHAPE,
    compile: bool = True,
    fed_steps: int = 3,
) -> str:
    """The table (see the module docstring); `batch` volumes per step (2 on a CPU, the paper's 24 on
    CUDA), `pairs` per volume, `repeat` timed calls after a warm-up, at volumes of `shape`;
    `compile` False leaves torch.compile out (minutes of compiling on a CPU)."""
    cuda = torch.cuda.is_available()
    device = torch.device("cuda" if cuda else "cpu")
    batch = batch or (PAPER_BATCH if cuda else 2)
    cores = usable_cpus()
    where = torch.cuda.get_device_name(device) if cuda else f"CPU, {cores} core(s) given"
    lines = [
        f"bench train ({where}; CPN {'x'.join(map(str, shape))}, {pairs} pairs per volume, batch {batch})"
    ]
    loaded = _loading(Path(directory), pairs, repeat)
    if loaded is None:
        lines.append(f"  data loading: no samples under {directory} (run the quickstart first); not measured")
    else:
        lines.append(
            f"  data loading (torch Dataset item: read, pair draw, observed mask; one process, {directory}): "
            f"{loaded[0] * 1e3:.1f} ms/volume, {1 / loaded[0]:.0f} volumes/s per DataLoader worker"
        )
    levers = bench_levers(device.type, shape, cores, compile)
    results = [(lever, _measure(lever, batch, pairs, repeat, device)) for lever in levers]
    base_m = results[0][1]
    if "error" in base_m:
        raise RuntimeError(f"the baseline step fails on this device: {base_m['error']}")
    base = batch / base_m["step"]
    for lever, m in results:
        voxels = np.prod(lever.shape) / np.prod(shape)
        lines.append(_row(lever.name, m, batch, None if lever is levers[0] else base, voxels))
    best_m = results[-1][1]
    best = batch / best_m["step"] if "error" not in best_m else base
    threads = levers[-1].speed.threads or cores
    single = [batch / m["step"] for lever, m in results if lever.name == ONE_THREAD and "error" not in m]
    per_core = (
        f"per core {single[0] / base:.1f}× (the chosen step on 1 thread)"
        if single
        else f"per core {best / threads / base:.1f}× on {threads} thread(s)"
    )
    lines.append(
        f"  speed-up {best / base:.1f}× (chosen {best:.2f} volumes/s against baseline {base:.2f} volumes/s; "
        f"{per_core})"
    )
    lines.append(_loss_agreement(batch, pairs, shape, device))
    if not cuda:
        lines.append(_crop_scores(shape, crop_shape(shape), device))
    if loaded is not None:
        lines.append(_fed(loaded[1], levers[-1].speed, batch, fed_steps, device))
    model = CPN().to(device)
    transform = InputTransform()
    if cuda:
        torch.cuda.reset_peak_memory_stats(device)
    b = _Batch.random(1, 1, shape, device, seed=3)
    x = transform(b.tsdf, b.observed)
    features_s = _timed(lambda: volume_logits(model, x, b.p1[0], b.p2[0]), device, repeat)
    many = 65536
    high = torch.tensor(shape, dtype=torch.float32) - 1
    q1, q2 = ((torch.rand(many, 3) * high).to(device) for _ in range(2))
    with torch.no_grad():
        levels = model.finish(model.features(x), 2 * many)
        size = torch.tensor(shape, dtype=torch.float32, device=device)
        head_s = _timed(lambda: model.pair_logits(levels, q1[None], q2[None], size), device, repeat)
    memory = f", peak GPU memory {torch.cuda.max_memory_allocated(device) / 2**30:.1f} GiB" if cuda else ""
    lines.append(
        f"  inference (float32, {torch.get_num_threads()} thread(s)): {1 / features_s:.2f} volumes/s "
        f"(transformed volume to features, one pair); {many / head_s:,.0f} pairs/s through the head "
        f"on computed features ({many} per chunk){memory}"
    )
    hours = PAPER_VOLUMES / best / 3600
    lines.append(
        f"  the paper's training (1,036 steps x 50 epochs x 24 volumes = {PAPER_VOLUMES:,} volumes) at "
        f"{best:.2f} volumes/s: {hours:,.1f} h ({hours / 24:,.1f} days) of compute on this device"
    )
    return "\n".join(lines)


def _describe(speed: StepSpeed, cores: int) -> str:
    parts = [
        name
        for name, on in (
            ("channels-last", speed.channels_last),
            ("bf16", speed.bf16),
            ("compile", speed.compile),
        )
        if on
    ]
    return ", ".join([*(parts or ["float32"]), f"{speed.threads or cores} thread(s)"]) + "; config [speed]"
