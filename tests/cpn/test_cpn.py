"""The CPN model, its sampler, input transform, augmentation, metrics and scorer on small volumes."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from datagen.cpn.inference import Scorer  # noqa: E402
from datagen.cpn.model import CPN, NUM_PARAMETERS, sample_features, sample_last_level  # noqa: E402
from datagen.cpn.precision import average_precision, pair_metrics  # noqa: E402
from datagen.cpn.train import pair_loss  # noqa: E402
from datagen.cpn.transform import InputTransform, augment, gaussian_kernel  # noqa: E402

SHAPE = (32, 32, 16)


def test_parameter_count_is_the_releases():
    assert sum(p.numel() for p in CPN().parameters()) == NUM_PARAMETERS == 4_160_873


def test_output_shapes_for_a_batch_of_volumes_and_pairs():
    torch.manual_seed(0)
    model = CPN()
    tsdf = torch.rand(3, 1, *SHAPE) * 2 - 1
    p = torch.rand(3, 7, 3) * torch.tensor(SHAPE, dtype=torch.float32)
    assert model(tsdf, p, p.flip(1)).shape == (3, 7)
    levels = model.features(tsdf)
    assert [tuple(x.shape) for x in levels] == [
        (3, 64, 4, 4, 2),
        (3, 32, 8, 8, 4),
        (3, 16, 16, 16, 8),
        (3, 8, 16, 16, 8),  # x7 before its upsampling and last convolution, applied at the pairs
    ]
    with pytest.raises(ValueError, match="multiples of 16"):
        model.features(torch.zeros(1, 1, 32, 32, 20))


def test_sampler_reads_the_voxel_coordinate_it_is_given():
    # A volume whose value is its x (y, z) index, sampled at random continuous voxel coordinates
    # (voxel (i, j, k) centred at integer (i, j, k)), returns that coordinate.
    rng = np.random.default_rng(0)
    size = torch.tensor(SHAPE, dtype=torch.float32)
    coords = torch.from_numpy(rng.uniform(0, np.array(SHAPE) - 1, (1, 50, 3)).astype(np.float32))
    for axis in range(3):
        index = torch.arange(SHAPE[axis], dtype=torch.float32)
        volume = index.reshape([-1 if a == axis else 1 for a in range(3)]).expand(SHAPE)[None, None]
        np.testing.assert_allclose(sample_features(volume, coords, size)[0, 0], coords[0, :, axis], atol=1e-4)
        # A coarser level (1/4) is corner-aligned: coordinate c reads its index c (n/4 - 1)/(n - 1).
        n = SHAPE[axis] // 4
        coarse = torch.arange(n, dtype=torch.float32).reshape([-1 if a == axis else 1 for a in range(3)])
        coarse = coarse.expand([s // 4 for s in SHAPE])[None, None]
        expected = coords[0, :, axis] * (n - 1) / (SHAPE[axis] - 1)
        np.testing.assert_allclose(sample_features(coarse, coords, size)[0, 0], expected, atol=1e-4)


def test_the_last_level_at_the_pairs_is_the_dense_level_sampled():
    # x7 finished on each point's 4x4x4 neighbourhood equals x7 computed whole (dec7's upsampling
    # and convolution, zero-padded) and sampled, inside, on the corner centres, on the top faces and
    # beyond them (the border), and so do the gradients it passes back.
    torch.manual_seed(0)
    model = CPN()
    size = torch.tensor(SHAPE, dtype=torch.float32)
    points = torch.rand(2, 40, 3) * (size - 1)
    points[0, :6] = torch.tensor(
        [[0, 0, 0], [31, 31, 15], [31, 0, 15], [-3, 40, 7.5], [30.5, 31, 15], [0.2, 31, 14.9]]
    )
    half = model.features(torch.rand(2, 1, *SHAPE) * 2 - 1)[3].detach().requires_grad_()
    dense = sample_features(model.dec7[1:](half), points, size)
    sparse = sample_last_level(half, model.dec7[2], points, size)
    assert sparse.shape == (2, 8, 40)
    torch.testing.assert_close(sparse, dense, rtol=1e-5, atol=1e-5)
    weights = torch.randn_like(dense)
    (g_dense,) = torch.autograd.grad((dense * weights).sum(), half)
    (g_sparse,) = torch.autograd.grad((sparse * weights).sum(), half)
    torch.testing.assert_close(g_sparse, g_dense, rtol=1e-5, atol=1e-5)


def test_input_transform_marks_unobserved_voxels_and_smooths():
    tsdf = torch.ones(1, 1, *SHAPE, dtype=torch.float16)
    observed = torch.ones(1, 1, *SHAPE, dtype=torch.bool)
    observed[..., 10:14, 10:14, 4:8] = False  # a hidden pocket reads 1 as stored, like free space
    raw = InputTransform(unobserved_negative=False, smooth_variance=0.0)
    assert torch.equal(raw(tsdf, None), tsdf.float())
    marked = InputTransform(unobserved_negative=True, smooth_variance=0.0)(tsdf, observed)
    assert marked[..., 11, 11, 5] == -1 and marked[..., 0, 0, 0] == 1 and (marked == -1).sum() == 64
    # Smoothing: a normalised kernel (constant volumes stay constant, borders too: replicated).
    kernel = gaussian_kernel(0.7)
    assert kernel.shape == (1, 1, 3, 3, 3) and float(kernel.sum()) == pytest.approx(1.0)
    assert float(kernel[0, 0, 1, 1, 1] / kernel[0, 0, 1, 1, 2]) == pytest.approx(np.exp(1 / 1.4))
    smooth = InputTransform()(tsdf, torch.ones_like(observed))
    assert torch.allclose(smooth, torch.ones_like(smooth))
    smooth = InputTransform()(tsdf, observed)
    inner, corner = float(kernel[0, 0, 1, 1, 1]), float(kernel[0, 0, 0, 0, 0])
    assert float(smooth[..., 12, 12, 6]) == pytest.approx(-1.0, abs=1e-6)  # all 27 neighbours -1
    assert float(smooth[..., 9, 9, 3]) == pytest.approx(1 - 2 * corner, abs=1e-6)  # one corner -1
    assert inner > corner
    with pytest.raises(ValueError, match="observed mask"):
        InputTransform()(tsdf, None)


def test_augmentation_keeps_the_tsdf_value_at_every_contact():
    rng = np.random.default_rng(1)
    tsdf = torch.from_numpy(rng.uniform(-1, 1, (1, 1, 16, 16, 16)).astype(np.float32))
    observed = torch.from_numpy(rng.random((1, 1, 16, 16, 16)) > 0.3)
    p = torch.from_numpy(rng.uniform(0, 15, (1, 40, 3)).astype(np.float32))
    size = torch.tensor([16.0, 16.0, 16.0])
    before = sample_features(tsdf, p, size)
    voxel = p.round().long()[0]  # the observed mask is read at voxel centres, by index

    def read(mask: torch.Tensor, at: torch.Tensor) -> torch.Tensor:
        return mask[0, at[:, 0], at[:, 1], at[:, 2]]

    outputs = set()
    for k in range(4):
        for flip_x in (False, True):
            for flip_y in (False, True):
                (v, o), (q, q2) = augment([tsdf[0], observed[0]], [p[0], voxel.float()], k, flip_x, flip_y)
                np.testing.assert_allclose(sample_features(v[None], q[None], size), before, atol=1e-5)
                assert torch.equal(read(o, q2.long()), read(observed[0], voxel))
                outputs.add(v.numpy().tobytes())
    assert len(outputs) == 8  # the eight symmetries of the square are distinct volumes


def test_loss_weights_positives_and_negatives_over_the_mask():
    logits = torch.tensor([[2.0, -1.0, 0.5, 9.0]])
    label = torch.tensor([[True, False, False, True]])
    mask = torch.tensor([[True, True, True, False]])  # the last pair is padding
    bce = torch.nn.functional.binary_cross_entropy_with_logits(logits, label.float(), reduction="none")
    expected = 0.4 * bce[0, 0] + 0.6 * (bce[0, 1] + bce[0, 2]) / 2
    assert float(pair_loss(logits, label, mask, 0.4, 0.6)) == pytest.approx(float(expected))
    no_positive = pair_loss(logits, label & False, mask, 0.4, 0.6)  # an absent class adds 0
    negative = torch.nn.functional.binary_cross_entropy_with_logits(logits, torch.zeros_like(logits))
    assert float(no_positive) == pytest.approx(
        0.6 * float(torch.nn.functional.softplus(logits[0, :3]).mean())
    )
    assert float(negative) > 0


def test_average_precision_and_rejection_per_pattern():
    # Ranked +, -, +, -: AP = (1/1 + 2/3) / 2.
    assert average_precision(np.array([0.9, 0.8, 0.7, 0.6]), np.array([1, 0, 1, 0], bool)) == pytest.approx(
        5 / 6
    )
    assert average_precision(np.array([0.5, 0.5]), np.array([1, 0], bool)) == pytest.approx(0.5)  # a tie
    assert average_precision(np.array([0.1, 0.9]), np.array([1, 0], bool)) == pytest.approx(0.5)
    probability = np.array([0.9, 0.2, 0.7, 0.4, 0.1, 0.6])
    label = np.array([1, 0, 0, 0, 0, 1], bool)
    pattern = np.array([0, 1, 1, 2, 2, 0], np.uint8)
    m = pair_metrics(probability, label, pattern)
    assert m["rejection"] == {"1": 0.5, "2": 1.0, "3": None}
    assert m["accuracy"] == pytest.approx(5 / 6) and m["pairs"] == 6


def test_one_fixed_batch_is_overfitted():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    tsdf = torch.from_numpy(rng.uniform(-1, 1, (2, 1, *SHAPE)).astype(np.float32))
    p1 = torch.from_numpy(rng.uniform(0, 15, (2, 32, 3)).astype(np.float32))
    p2 = torch.from_numpy(rng.uniform(0, 15, (2, 32, 3)).astype(np.float32))
    label = torch.from_numpy(rng.random((2, 32)) < 0.5)
    mask = torch.ones_like(label)
    model = CPN()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(20):
        loss = pair_loss(model(tsdf, p1, p2), label, mask, 0.4, 0.6)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < losses[0] / 5, losses[::5]


def test_scorer_gives_the_training_forward_numbers_in_any_chunking():
    torch.manual_seed(2)
    rng = np.random.default_rng(2)
    model = CPN()
    tsdf = rng.uniform(-1, 1, SHAPE).astype(np.float16)
    observed = rng.random(SHAPE) > 0.2
    p1, p2 = (rng.uniform(0, 15, (37, 3)).astype(np.float32) for _ in range(2))
    transform = InputTransform()
    x = transform(torch.from_numpy(tsdf)[None, None], torch.from_numpy(observed)[None, None])
    with torch.no_grad():
        expected = torch.sigmoid(model(x, torch.from_numpy(p1)[None], torch.from_numpy(p2)[None]))[0].numpy()
    for chunk in (5, 37, 1000):
        got = Scorer(model, transform, torch.device("cpu"), chunk=chunk).score(tsdf, p1, p2, observed)
        assert got.shape == (37,) and ((got >= 0) & (got <= 1)).all()
        np.testing.assert_allclose(got, expected, atol=1e-6)
    with pytest.raises(ValueError, match="observed mask"):
        Scorer(model, transform, torch.device("cpu")).score(tsdf, p1, p2)
