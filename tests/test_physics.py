"""MuJoCo grasp trials (datagen.physics, datagen.trials): real simulations, one core, a few seconds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from datagen.errors import ItemError
from datagen.physics import HandSpec, ObjectSpec, PhysicsProfile, build_model, hand_spec
from datagen.trials import REASONS, TrialProtocol, run_trials

BOX = {"type": "box", "size": [0.04, 0.05, 0.08]}
STEEL = 7850.0  # kg/m³: heavy enough that μ = 0.05 cannot carry 1 g with 2 × 70 N (7 N < 12.3 N)


def grasp(p1, p2, a):
    return (np.array([p1], float), np.array([p2], float), np.array([a], float))


# the box's two x faces, hand coming from +y (the palm, 37.5 mm behind e, clears the 25 mm half-depth)
BOX_FACES = grasp([-0.02, 0.0, 0.0], [0.02, 0.0, 0.0], [0.0, -1.0, 0.0])


def reason(r, i=0):
    return REASONS[r["reason"][i]]


def test_sphere_through_centre_succeeds():
    sphere = ObjectSpec.from_primitive({"type": "sphere", "radius": 0.02})
    r = run_trials(sphere, grasp([-0.02, 0, 0], [0.02, 0, 0], [0, 0, -1]))
    assert r["success"][0], reason(r)
    assert r["closing_linear"][0] < 0.002 and r["shaking_linear"][0] < 0.005
    assert not r["pregrasp_collision"][0] and not r["diverged"][0]


def test_box_opposite_faces_succeeds():
    r = run_trials(ObjectSpec.from_primitive(BOX), BOX_FACES)
    assert r["success"][0], reason(r)
    assert r["shaking_angular"][0] < math.radians(2)


def test_low_friction_box_fails_in_load_phase():
    protocol = TrialProtocol()
    held = run_trials(
        ObjectSpec.from_primitive(BOX, density=STEEL, friction=1.0), BOX_FACES, protocol=protocol
    )
    assert held["success"][0], reason(held)
    r = run_trials(ObjectSpec.from_primitive(BOX, density=STEEL, friction=0.05), BOX_FACES, protocol=protocol)
    assert not r["success"][0]
    assert reason(r) in ("dropped", "slipped")
    assert r["closing_linear"][0] < 0.002  # closing was fine ...
    load_end = protocol.load_time * len(protocol.load_axes)
    assert r["failure_time"][0] < load_end  # ... it slipped under the 1 g loads


def test_grasp_across_box_edge_fails():
    # contacts on two adjacent faces of a 4 cm cube (-x face and +y face)
    p1, p2 = np.array([-0.02, -0.01, 0.0]), np.array([0.0, 0.02, 0.0])
    g = (p2 - p1) / np.linalg.norm(p2 - p1)
    score = abs(g @ [1, 0, 0]) * abs(g @ [0, 1, 0])  # cos α1 · cos α2 with the face normals
    assert score < 0.5
    cube = ObjectSpec.from_primitive({"type": "box", "size": [0.04, 0.04, 0.04]})
    r = run_trials(cube, grasp(p1, p2, [0, 0, -1]))
    assert not r["pregrasp_collision"][0]
    assert not r["success"][0], reason(r)


def test_too_heavy_for_finger_force_fails():
    weak = HandSpec(max_force=20.0)  # 2 × 20 N × μ 1 = 40 N < 5 kg × 9.81
    heavy = ObjectSpec.from_primitive(BOX, density=5.0 / (0.04 * 0.05 * 0.08))
    assert build_model(heavy, weak).object_mass == pytest.approx(5.0)
    r = run_trials(heavy, BOX_FACES, hand=weak)
    assert not r["success"][0]
    assert reason(r) in ("dropped", "slipped")


def test_penetrating_pregrasp_is_flagged_and_not_simulated():
    # contacts 1.5 cm inside the 4 cm box: the open fingers (opening 3 cm) sit 5 mm inside it
    r = run_trials(ObjectSpec.from_primitive(BOX), grasp([-0.005, 0, 0], [0.005, 0, 0], [0, -1, 0]))
    assert r["pregrasp_collision"][0] and not r["success"][0]
    assert reason(r) == "pregrasp_collision"
    assert np.isnan(r["closing_linear"][0]) and np.isnan(r["closing_time"][0])


def _five_grasps():
    # X = index 2, the box face grasp; the others: other approaches, an edge grasp, a penetration
    p1 = np.array([[-0.02, 0, 0.01], [-0.02, 0, -0.01], [-0.02, 0, 0], [-0.01, 0, 0], [-0.02, -0.02, 0]])
    p2 = np.array([[0.02, 0, 0.01], [0.02, 0, -0.01], [0.02, 0, 0], [0.01, 0, 0], [0.0, 0.025, 0]])
    a = np.array([[0, -1, 0], [0, 1, 0], [0, -1, 0], [0, -1, 0], [0, 0, -1]], float)
    return p1, p2, a


def _equal(r1, r2, i1=slice(None), i2=slice(None)):
    for k in r1:
        np.testing.assert_array_equal(r1[k][i1], r2[k][i2], err_msg=k)


def test_deterministic_and_independent_of_batch_and_threads():
    box = ObjectSpec.from_primitive(BOX)
    p1, p2, a = _five_grasps()
    batch = run_trials(box, (p1, p2, a))
    again = run_trials(box, (p1, p2, a))
    _equal(batch, again)
    alone = run_trials(box, (p1[2:3], p2[2:3], a[2:3]))
    _equal(alone, batch, 0, slice(2, 3))
    assert alone["success"][0]
    threaded = run_trials(box, (p1, p2, a), threads=2, chunk=2)
    _equal(batch, threaded)


def test_convex_parts_object():
    # the same 4 x 5 x 8 cm box as two convex halves (split at z = 0)
    corners = np.array([[x, y, z] for x in (-0.02, 0.02) for y in (-0.025, 0.025) for z in (0, 1)], float)
    low, high = corners.copy(), corners.copy()
    low[:, 2] = np.where(corners[:, 2] > 0, 0.0, -0.04)
    high[:, 2] = np.where(corners[:, 2] > 0, 0.04, 0.0)
    obj = ObjectSpec.from_parts([low, high])
    tm = build_model(obj)
    assert tm.object_mass == pytest.approx(150 * 0.04 * 0.05 * 0.08, rel=1e-6)
    r = run_trials(obj, BOX_FACES)
    assert r["success"][0], reason(r)


def test_degenerate_convex_part_raises_item_error():
    good = np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0], [0, 0, 0.02]], float)
    collinear = np.array([[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0]], float)
    with pytest.raises(ItemError, match="convex part 1"):
        build_model(ObjectSpec.from_parts([good, collinear]))
    flat = np.array([[0, 0, 0], [0.02, 0, 0], [0, 0.02, 0], [0.02, 0.02, 0]], float)
    with pytest.raises(ItemError, match="degenerate"):
        run_trials(ObjectSpec.from_parts([flat]), BOX_FACES)


@pytest.mark.parametrize("load_g", [1e6, 1e30])
def test_diverged_trial_is_flagged_not_raised(load_g, tmp_path, monkeypatch):
    # absurd loads: 1e6 g passes the velocity limit, 1e30 g makes MuJoCo warn (bad qacc) and reset
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to ./MUJOCO_LOG.TXT
    box = ObjectSpec.from_primitive(BOX)
    p1, p2, a = _five_grasps()
    r = run_trials(box, (p1[1:3], p2[1:3], a[1:3]), protocol=TrialProtocol(load_g=load_g))
    assert r["diverged"].all() and not r["success"].any()
    assert [reason(r, i) for i in range(2)] == ["diverged", "diverged"]
    assert np.isfinite(r["closing_linear"]).all()  # closing (no load yet) was fine


def test_hand_spec_matches_shared_gripper():
    from datagen.gripper import load_gripper

    spec = hand_spec(load_gripper("panda"))
    assert spec == HandSpec()
    assert spec.max_force == 70.0 and spec.max_opening == 0.08


def test_profile_round_trip():
    p = PhysicsProfile(cone="elliptic", impratio=10.0)
    assert PhysicsProfile.from_dict(p.as_dict()) == p
