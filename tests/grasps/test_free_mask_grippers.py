"""The fast free mask against python-fcl for both built-in grippers: never free where fcl collides."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from datagen.grasps.approach import approach0
from datagen.grasps.check_tables import _SLACK, _bin_geometry, _width_grid, collider_motion, gripper_tables
from datagen.grasps.collision import free_mask_fcl
from datagen.grasps.free_mask import _set_bits, free_mask
from datagen.grasps.gripper_file import load_gripper


def _objects() -> list[trimesh.Trimesh]:
    torus = trimesh.creation.torus(0.035, 0.012, major_sections=32, minor_sections=16)
    cup = trimesh.creation.annulus(0.02, 0.032, 0.09, sections=32)
    box = trimesh.creation.box((0.05, 0.03, 0.12)).subdivide()
    return [torus, cup, box]


@pytest.mark.parametrize("name", ["panda", "robotiq_2f85"])
def test_no_false_free_at_five_openings(name):
    gripper = load_gripper(name)
    rng = np.random.default_rng(11)
    margin, top = gripper.opening_margin, gripper.max_opening
    # five openings: four below the maximum (w + margin) and the full opening
    widths = np.r_[np.linspace(0.004, top - margin - 0.01, 4), top - 0.002]
    openings = gripper.opening(widths)
    assert len(np.unique(openings)) == 5
    approaches, total, free_total, collide_total = 8, 0, 0, 0
    for mesh in _objects():
        n = 90
        w = np.repeat(widths, n // 5)
        g = rng.normal(size=(len(w), 3))
        g /= np.linalg.norm(g, axis=1, keepdims=True)
        # contacts near and inside the surface: poses that touch, graze and miss
        p1 = mesh.sample(len(w), seed=int(rng.integers(1 << 30))) + rng.normal(scale=0.01, size=(len(w), 3))
        p2 = p1 + w[:, None] * g
        a0 = approach0(g)
        fast = free_mask(gripper, mesh.vertices, mesh.faces, p1, p2, a0, approaches)
        exact = free_mask_fcl(gripper, mesh.vertices, mesh.faces, p1, p2, a0, approaches)
        assert not (fast & ~exact).any(), f"{name}: called free where python-fcl collides"
        total += fast.size
        free_total += int(exact.sum())
        collide_total += int((~exact).sum())
        # a call colliding where fcl is free needs a witness fcl misses: rare
        assert (~fast & exact).sum() <= 0.01 * fast.size
    assert total >= 2000
    assert free_total > 50 and collide_total > 1000  # both outcomes occur


def test_moving_collider_tables_hold_every_depth_and_no_more():
    """A translating collider whose depth changes with the width (the 2F-85's palm and fingers)
    has its tables built per bin of widths over the bin's depth intervals: the outer geometry
    holds every width's interval (the guarantee), grown by no more than the step between two
    neighbouring widths, and the inner margin stays that small where the intervals overlap."""
    gripper = load_gripper("robotiq_2f85")
    tables = gripper_tables(gripper, 8)
    grid = _width_grid(gripper)
    motion = collider_motion(gripper, tables.colliders, grid)
    moving = [c for c, col in enumerate(tables.colliders) if col.moves_z]
    assert len(moving) == 3  # the palm and both fingers
    sweeps = 0.0
    for c in moving:
        col = tables.colliders[c]
        for lo, hi in zip(tables.edges[c][:-1], tables.edges[c][1:], strict=True):
            rows = np.flatnonzero((grid >= lo) & (grid <= hi))
            span = slice(rows[0], rows[-1] + 1)
            zlo, zhi = motion.zlo[c, span], motion.zhi[c, span]
            step = np.abs(np.diff(np.c_[zlo, zhi], axis=0)).max(initial=0.0)
            (_, _, outer), _, grow = _bin_geometry(col, motion, c, span)
            bottom, top = col.vertices[:, 2].min(), col.vertices[:, 2].max()
            assert outer[:, 2].min() <= bottom + zlo.min() and outer[:, 2].max() >= top + zhi.max()
            assert outer[:, 2].min() >= bottom + zlo.min() - step - 2 * _SLACK
            assert outer[:, 2].max() <= top + zhi.max() + step + 2 * _SLACK
            if zlo.max() <= zhi.min():  # one depth inside every interval of the bin
                assert grow <= step + 2 * _SLACK
            sweeps = max(sweeps, float((zhi - zlo).max()))
    assert sweeps > 0.005  # the fingers advance several mm as they close: the bound above bites


def test_set_bits_lists_every_set_bit_once():
    rng = np.random.default_rng(3)
    bits = rng.random((500, 64)) < 0.1
    bits[::7] = False  # zero words among them
    words = np.packbits(bits, axis=1, bitorder="little").view(np.uint64).ravel()
    index, bit = _set_bits(words)
    found = sorted(zip(index.tolist(), bit.tolist(), strict=True))
    assert found == sorted(map(tuple, np.argwhere(bits).tolist()))
