"""The step's speed levers (datagen.cpn.speed) and crops: the same losses as the float32 step within
stated tolerances, crop windows that keep every contact's voxel, and `datagen bench train` at a
reduced size."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from conftest import write_samples_dataset  # noqa: E402

from datagen.cpn.model import CPN  # noqa: E402
from datagen.cpn.speed import CPU_DEFAULT, FLOAT32, StepSpeed, usable_cpus  # noqa: E402
from datagen.cpn.train import load_train_config, pair_loss, train  # noqa: E402
from datagen.errors import DatagenError  # noqa: E402
from datagen.loaders import crop_window, iter_samples, training_item  # noqa: E402

SHAPE = (32, 32, 16)


def _losses(speed: StepSpeed, steps: int = 3) -> list[float]:
    """The losses of `steps` Adam steps on one fixed batch from the same initial weights."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.uniform(-1, 1, (2, 1, *SHAPE)).astype(np.float32))
    p1, p2 = (torch.from_numpy(rng.uniform(0, 15, (2, 64, 3)).astype(np.float32)) for _ in range(2))
    label = torch.from_numpy(rng.random((2, 64)) < 0.5)
    model = CPN()
    net = speed.prepare(model)
    optimizer = torch.optim.Adam(model.parameters(), lr=5e-4)
    out = []
    for _ in range(steps):
        with speed.autocast(torch.device("cpu")):
            logits = net(speed.input(x), p1, p2)
        loss = pair_loss(logits, label, torch.ones_like(label), 0.4, 0.6)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        out.append(float(loss.detach()))
    return out


def test_channels_last_and_bf16_steps_give_the_float32_losses():
    reference = _losses(FLOAT32)
    assert reference[-1] < reference[0]  # the steps learn, so later losses test the updates too
    # channels-last reorders the same float32 sums: equal to rounding (measured ~2e-7 relative)
    np.testing.assert_allclose(_losses(replace(FLOAT32, channels_last=True)), reference, rtol=1e-5)
    # the CPU default is that step (bf16 off: PyTorch 2.13's CPU bf16 step gave NaN losses on this
    # batch in 4 of 6 repeats on one thread, see schemas/train.v1.json)
    assert not CPU_DEFAULT.bf16
    np.testing.assert_allclose(_losses(replace(CPU_DEFAULT, threads=1)), reference, rtol=1e-5)


def test_the_default_config_picks_a_step_per_device_kind():
    speed = load_train_config(None)["speed"]
    assert StepSpeed.of(speed, torch.device("cpu")) == CPU_DEFAULT
    assert StepSpeed.of(speed, torch.device("cuda", 0)) == StepSpeed(**speed["cuda"])
    assert CPU_DEFAULT.intra_op_threads(processes=64) == 1  # never below one thread
    assert replace(CPU_DEFAULT, threads=3).intra_op_threads(processes=2) == 3
    # the loader: in the training process on a CPU (a worker takes the step's cores), one worker on
    # CUDA; train.workers (-1 by default) overrides both
    assert (CPU_DEFAULT.workers, StepSpeed.of(speed, torch.device("cuda", 0)).workers) == (0, 1)
    assert load_train_config(None)["train"]["workers"] == -1


def test_a_crop_keeps_every_drawn_contact_and_its_voxel(tmp_path):
    dataset = write_samples_dataset(tmp_path / "data", scenes=3, pairs=40)
    crop = (16, 16, 16)
    for _, sample in iter_samples(dataset):
        for seed in range(4):
            item = training_item(sample, 12, np.random.default_rng(seed), crop)
            assert item["tsdf"].shape == (1, *crop) and item["observed"].shape == (1, *crop)
            n = int(item["mask"].sum())
            assert n > 0  # the window is centred on a positive pair, which lies inside it
            p1, p2 = item["p1_voxel"][:n], item["p2_voxel"][:n]
            for p in (p1, p2):
                assert np.all(p >= 0) and np.all(p <= np.array(crop) - 1)
            # the window's corner is whole voxels: each contact's voxel holds the full volume's value
            origin, _ = crop_window(sample, crop, np.random.default_rng(seed))  # the item's first draw
            for p in (p1, p2):
                i = np.round(p).astype(int)
                assert np.array_equal(item["tsdf"][0][tuple(i.T)], sample["tsdf"][tuple((i + origin).T)])
        full = training_item(sample, 12, np.random.default_rng(0))  # no crop: the old item
        assert full["tsdf"].shape == (1, *sample["tsdf"].shape)


def test_a_crop_larger_than_the_volumes_is_refused_before_any_work(tmp_path):
    dataset = write_samples_dataset(tmp_path / "data", scenes=3)
    config = tmp_path / "crop.toml"
    config.write_text("[train]\ncrop = [32, 32, 32]\n")  # the volumes are 32 x 32 x 16
    with pytest.raises(DatagenError, match=r"crop.toml: train.crop = \[32, 32, 32\] .*\[32, 32, 16\]"):
        train(dataset, tmp_path / "run", config, progress=False)
    assert not (tmp_path / "run").exists()


def test_bench_train_prints_the_baseline_the_chosen_step_and_their_ratio(tmp_path):
    from datagen.tools.bench.train import bench

    dataset = write_samples_dataset(tmp_path / "data", scenes=3)
    out = bench(str(dataset), batch=1, pairs=8, repeat=1, shape=(32, 32, 32), compile=False, fed_steps=1)
    rate = r"([\d.]+) volumes/s"
    baseline = re.search(
        r"baseline step float32, default memory format, 1 thread, x7 whole: \d+ ms/volume, " + rate, out
    )
    chosen = re.search(r"chosen step \(.*?; config \[speed\]\): \d+ ms/volume, " + rate, out)
    speed_up = re.search(r"speed-up ([\d.]+)× \(chosen ([\d.]+) volumes/s against baseline ([\d.]+)", out)
    assert baseline and chosen and speed_up, out
    assert float(speed_up[2]) == float(chosen[1]) and float(speed_up[3]) == float(baseline[1])
    assert float(speed_up[1]) == pytest.approx(float(chosen[1]) / float(baseline[1]), abs=0.06)
    levers = ("x7 finished at the pairs", "channels-last 3D", "bf16 autocast", "oneDNN off")
    for lever in (
        *levers,
        "intra-op threads",
        "crop 32x32x16",
        "crop 32x32x16 \\+ the chosen step on 1 thread",
    ):
        assert re.search(
            rf"  {lever}.*x baseline \(\d+ CPU-ms/volume\) \| forward \d+ ms/volume, raw Conv3d stack \d+",
            out,
        ), lever
    assert re.search(r"relative difference: bf16 [\d.e+-]+, channels-last [\d.e+-]+, both [\d.e+-]+", out)
    assert "DataLoader 0 workers" in out and "data loading" in out
    if usable_cpus() > 1:  # the per-core figure is the chosen step's on one thread
        assert re.search(r"  the chosen step on 1 thread: \d+ ms/volume, " + rate, out)
        assert "(the chosen step on 1 thread)" in speed_up.string


def test_bench_train_on_cuda_times_the_papers_step_in_float32_bf16_and_compiled():
    from datagen.tools.bench.train import PAPER_BATCH, bench_levers
    from datagen.tools.bench.train import SHAPE as PAPER_SHAPE

    levers = bench_levers("cuda", PAPER_SHAPE, cores=16, compile=True)
    assert [lever.shape for lever in levers] == [PAPER_SHAPE] * len(levers) == [(128, 128, 96)] * 6
    assert levers[0].whole_x7 and not levers[1].whole_x7 and not levers[-1].whole_x7  # as the trainer
    steps = [(lever.speed.bf16, lever.speed.compile) for lever in levers]
    assert steps[0] == (False, False) and (True, False) in steps and (True, True) in steps
    assert levers[-1].speed == StepSpeed.of(load_train_config(None)["speed"], torch.device("cuda"))
    assert PAPER_BATCH == 24 and not any(lever.onednn is False for lever in levers)
