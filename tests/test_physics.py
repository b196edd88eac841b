"""MuJoCo grasp trials (datagen.physics, datagen.trials): real simulations, one core, a few seconds."""

from __future__ import annotations

import functools
import json
import math
from dataclasses import asdict

import mujoco
import numpy as np
import pytest
import trimesh

from datagen.antipodal import analyze_mesh
from datagen.approach import approach_vectors
from datagen.errors import ItemError
from datagen.gripper import Gripper, grasp_frame, load_gripper
from datagen.physics import PAD_TOLERANCE, HandSpec, ObjectSpec, PhysicsProfile, build_model, hand_spec
from datagen.primitives import primitive_mesh
from datagen.trials import REASONS, TrialProtocol, _initial_states, run_trials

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
    spec = hand_spec(load_gripper("panda"))
    assert spec == HandSpec()
    assert spec.max_force == 70.0 and spec.max_opening == 0.08
    json.dumps(asdict(spec))  # stored as the validated shard's "hand" attribute


def _posed_hulls(gripper: Gripper, frame: np.ndarray, opening: float) -> list[np.ndarray]:
    """Vertices [V,3] of each part's convex hull at a grasp frame and opening (the analysis' view)."""
    return [
        trimesh.transform_points(mesh.convex_hull.vertices, frame @ pose)
        for mesh, pose in gripper.collision_meshes(opening)
    ]


def test_hand_colliders_are_the_gripper_meshes() -> None:
    # the pregrasp check's geoms, posed by MuJoCo, are the hulls the analysis tests, vertex for vertex
    gripper = load_gripper("panda")
    tm = build_model(ObjectSpec.from_primitive({"type": "sphere", "radius": 0.01}))
    m, d = tm.check_model, mujoco.MjData(tm.check_model)
    frame = np.eye(4)  # the trial's world frame is the grasp frame
    for opening in (0.02, 0.061):
        x0 = _initial_states(tm, frame[None], np.array([opening]))[0]
        mujoco.mj_setState(m, d, x0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        mujoco.mj_fwdPosition(m, d)
        expected = _posed_hulls(gripper, frame, opening)  # hand, +y finger, -y finger
        for name, want in zip(("palm0", "finger2_0_check", "finger1_0_check"), expected, strict=True):
            g = m.geom(name).id
            assert m.geom_contype[g] and m.geom_conaffinity[g]
            mesh = m.geom_dataid[g]
            v = m.mesh_vert[m.mesh_vertadr[mesh] : m.mesh_vertadr[mesh] + m.mesh_vertnum[mesh]]
            got = d.geom_xpos[g] + v @ d.geom_xmat[g].reshape(3, 3).T
            assert len(got) == len(want)
            assert np.abs(got[:, None] - want[None]).max(-1).min(1).max() < 1e-6, name
    # the pad sticks out of the finger mesh's hull by at most PAD_TOLERANCE (0.5 mm)
    hull = gripper.fingers[0].mesh.convex_hull
    finger = trimesh.Trimesh(HandSpec().finger_hulls[0].array()).convex_hull
    assert finger.volume == pytest.approx(hull.volume, rel=1e-4)
    pad = HandSpec().pad
    corners = np.array(
        [
            [x, y, z]
            for x in (pad.lo[0], pad.hi[0])
            for y in (pad.lo[1], pad.hi[1])
            for z in (pad.lo[2], pad.hi[2])
        ]
    )
    assert trimesh.proximity.signed_distance(finger, corners).min() > -PAD_TOLERANCE - 1e-6
    # the dynamics collide the finger hull cut behind the pad, the pregrasp check the whole one
    cut, whole = (m.geom(f"finger2_0{s}").id for s in ("", "_check"))
    assert tm.model.geom_contype[cut] and not tm.model.geom_contype[whole]
    assert not m.geom_contype[cut]


PREGRASP_PRIMITIVES = (
    {"type": "box", "size": [0.037, 0.037, 0.148]},
    {"type": "cylinder", "radius": 0.02, "height": 0.1},
    {"type": "sphere", "radius": 0.025},
)
# enough of the protocol to close and hold; the pregrasp check does not depend on the rest
SHORT = TrialProtocol(load_time=0.05, load_ramp=0.01, shake_cycles=1, shake_frequency=10.0)


@functools.lru_cache(maxsize=len(PREGRASP_PRIMITIVES))
def _analysis(index: int, num_approaches: int = 16) -> tuple:
    """(mesh, analysis, p1, p2, approach vectors [N,A,3]) of PREGRASP_PRIMITIVES[index]."""
    mesh = primitive_mesh(PREGRASP_PRIMITIVES[index], 0.004)
    gripper = load_gripper("panda")
    res = analyze_mesh(mesh.vertices, mesh.faces, mesh.vertex_normals, gripper, num_approaches=num_approaches)
    p1, p2 = res["p1"].astype(np.float64), res["p2"].astype(np.float64)
    vectors = approach_vectors(p2 - p1, res["approach0"].astype(np.float64), num_approaches)
    return mesh, res, p1, p2, vectors


def test_pregrasp_check_agrees_with_the_analysis() -> None:
    # Analysis-free approaches of analytic positives are not pregrasp collisions in MuJoCo. Two
    # thirds of the sample sit next to a colliding approach, where the object is nearly touching
    # the gripper and a few mm of collider decide. The box colliders of the first physics model
    # flagged 3 of these 102 (15 % of such approaches on the box) and 38 % of the trials the
    # validate stage picks on the quickstart primitives (docs/calibration.md).
    rng = np.random.default_rng(7)
    flagged, total = 0, 0
    for index, prim in enumerate(PREGRASP_PRIMITIVES):
        _, res, p1, p2, vectors = _analysis(index)
        free = res["free"]
        positive = free & res["label"][:, None]
        boundary = np.flatnonzero(positive & ~(np.roll(free, 1, axis=1) & np.roll(free, -1, axis=1)))
        anywhere = np.flatnonzero(positive)
        n_boundary = min(22, len(boundary))
        pick = np.concatenate(
            [
                rng.choice(boundary, n_boundary, replace=False),
                rng.choice(anywhere, 34 - n_boundary, replace=False),
            ]
        )
        pair, approach = np.unravel_index(np.sort(pick), free.shape)
        r = run_trials(
            ObjectSpec.from_primitive(prim), (p1[pair], p2[pair], vectors[pair, approach]), protocol=SHORT
        )
        flagged += int(r["pregrasp_collision"].sum())
        total += len(pair)
        assert not r["diverged"].any()
        assert r["success"][~r["pregrasp_collision"]].mean() > 0.8, [
            reason(r, i) for i in np.flatnonzero(~r["success"])
        ]
    assert total >= 100
    assert flagged <= 0.02 * total, f"{flagged}/{total} analysis-free positives flagged pregrasp_collision"


def _deepest_vertex(gripper: Gripper, vertices: np.ndarray, frame: np.ndarray, opening: float) -> float:
    """How deep (m) the object's deepest vertex lies inside any of the gripper's part hulls."""
    deepest = -np.inf
    for mesh, pose in gripper.collision_meshes(opening):
        hull = mesh.convex_hull  # cached by trimesh
        local = trimesh.transform_points(vertices, np.linalg.inv(frame @ pose))
        signed = local @ hull.face_normals.T - (hull.face_normals * hull.triangles[:, 0]).sum(1)
        deepest = max(deepest, float((-signed.max(1)).max()))  # > 0: inside, by the nearest face
    return deepest


def test_deep_analysis_collisions_are_flagged() -> None:
    # the converse: approaches the analysis finds colliding, with an object vertex ≥ 3 mm inside a
    # gripper part (so MuJoCo's penetration depth is ≥ 3 mm), are rejected before simulation
    gripper = load_gripper("panda")
    rng = np.random.default_rng(11)
    for index, prim in enumerate(PREGRASP_PRIMITIVES[:2]):  # the sphere's approaches are all free
        mesh, res, p1, p2, vectors = _analysis(index)
        pair, approach = np.nonzero(~res["free"])
        pick = rng.choice(len(pair), 60, replace=False)
        pair, approach = pair[pick], approach[pick]
        frames = grasp_frame(p1[pair], p2[pair], vectors[pair, approach])
        openings = gripper.opening(np.linalg.norm(p2[pair] - p1[pair], axis=1))
        depth = np.array(
            [_deepest_vertex(gripper, mesh.vertices, f, o) for f, o in zip(frames, openings, strict=True)]
        )
        deep = depth >= 0.003
        assert deep.sum() >= 10
        r = run_trials(
            ObjectSpec.from_primitive(prim),
            (p1[pair[deep]], p2[pair[deep]], vectors[pair[deep], approach[deep]]),
        )
        assert r["pregrasp_collision"].all(), prim
        assert (r["reason"] == REASONS.index("pregrasp_collision")).all()


def test_profile_round_trip():
    p = PhysicsProfile(cone="elliptic", impratio=10.0)
    assert PhysicsProfile.from_dict(p.as_dict()) == p
