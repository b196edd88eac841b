"""TSDF fusion: snapshot frame counts, surface accuracy, sign and visibility conventions."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from datagen.geometry.primitives import primitive_mesh
from datagen.geometry.tray import FLOOR_Z, tray_mesh
from datagen.scenes.cameras import camera_poses, intrinsics, render_depth
from datagen.scenes.tsdf import (
    VOLUME_ORIGIN,
    VOXEL_SIZE,
    fuse_snapshots,
    observed_surface,
    sample_volume,
    voxel_centers,
)

BOX_CENTRE = np.array([0.03, -0.02, FLOOR_Z + 0.02])  # 0.05 × 0.08 × 0.04 box lying on the floor
SPHERE_CENTRE = np.array([-0.06, 0.05, FLOOR_Z + 0.03])  # radius 0.03, touching the floor


@pytest.fixture(scope="module")
def scene() -> dict:
    box = primitive_mesh({"type": "box", "size": [0.05, 0.08, 0.04]}, 0.003).apply_translation(BOX_CENTRE)
    sphere = primitive_mesh({"type": "sphere", "radius": 0.03}, 0.003).apply_translation(SPHERE_CENTRE)
    mesh = trimesh.util.concatenate([tray_mesh(), box, sphere])
    K = intrinsics(640, 480, 42.0)
    E = camera_poses(np.random.default_rng(0), 20)
    depth = render_depth(mesh, E, K, 640, 480)
    tsdf, weight = fuse_snapshots(depth, K, E)
    return {"mesh": mesh, "K": K, "E": E, "depth": depth, "tsdf": tsdf, "weight": weight}


def test_layout_and_conventions(scene):
    tsdf, weight = scene["tsdf"], scene["weight"]
    assert tsdf.shape == weight.shape == (4, 128, 128, 96)
    assert tsdf.dtype == np.float16 and weight.dtype == np.uint8
    assert tsdf.min() >= -1 and tsdf.max() <= 1
    assert np.all(tsdf[weight == 0] == 1)  # unobserved = 1
    assert [int(w.max()) for w in weight] == [5, 10, 14, 19]
    centres = voxel_centers()
    np.testing.assert_allclose(centres[0, 0, 0], np.asarray(VOLUME_ORIGIN) + VOXEL_SIZE / 2)
    np.testing.assert_allclose(centres[-1, -1, -1], [0.1905, 0.1905, 0.2955])
    # Sign: positive in free space, negative inside, ~0 on the surface (box top at z = 0.05).
    ts = tsdf[-1].astype(np.float32)
    top = BOX_CENTRE + [0, 0, 0.02]
    values = sample_volume(ts, np.stack([top + [0, 0, 0.006], top - [0, 0, 0.005], top]))
    assert values[0] > 0.3 and values[1] < -0.3 and abs(values[2]) < 0.05


def _zero_crossings(tsdf: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """World points [N,3] where the TSDF changes sign between two observed neighbour voxels."""
    out = []
    for axis in range(3):
        lo = tuple(slice(0, -1) if a == axis else slice(None) for a in range(3))
        hi = tuple(slice(1, None) if a == axis else slice(None) for a in range(3))
        f0, f1 = tsdf[lo], tsdf[hi]
        m = (weight[lo] > 0) & (weight[hi] > 0) & ((f0 < 0) != (f1 < 0))
        idx = np.argwhere(m).astype(np.float64)
        idx[:, axis] += f0[m] / (f0[m] - f1[m])
        out.append(np.asarray(VOLUME_ORIGIN) + (idx + 0.5) * VOXEL_SIZE)
    return np.concatenate(out)


def test_noise_free_zero_crossing_lies_on_the_true_surface(scene):
    import open3d as o3d

    points = _zero_crossings(scene["tsdf"][-1].astype(np.float32), scene["weight"][-1])
    assert len(points) > 1000
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(
        o3d.core.Tensor(scene["mesh"].vertices.astype(np.float32)),
        o3d.core.Tensor(scene["mesh"].faces.astype(np.uint32)),
    )
    dist = rc.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()
    assert (dist < VOXEL_SIZE).mean() >= 0.95


def test_contact_on_a_face_resting_on_the_tray_is_not_visible(scene):
    ts, w = scene["tsdf"][-1].astype(np.float32), scene["weight"][-1]
    bottom = BOX_CENTRE - [0, 0, 0.02]  # on the floor, under the box
    under_sphere = SPHERE_CENTRE - [0, 0, 0.03]
    top = BOX_CENTRE + [0, 0, 0.02]
    side = BOX_CENTRE + [0.025, 0.0, 0.0]
    sphere_top = SPHERE_CENTRE + [0, 0, 0.03]
    pts = np.stack([bottom, under_sphere, top, side, sphere_top])
    visible = observed_surface(ts, w, pts, VOLUME_ORIGIN, VOXEL_SIZE, thresh=0.35)
    np.testing.assert_array_equal(visible, [False, False, True, True, True])
    hidden = pts[:2]
    unobserved = sample_volume(w.astype(np.float32), hidden) == 0
    inside = sample_volume(ts, hidden) < -0.35
    assert np.all(unobserved | inside)
    # Outside the volume: never visible.
    assert not observed_surface(ts, w, np.array([[0.5, 0.0, 0.05]]))[0]


def test_snapshots_hold_exactly_their_frame_counts():
    # Small and coarse: every snapshot weight equals the number of frames that observed the voxel.
    W, H = 120, 90
    K = intrinsics(W, H, 42.0)
    E = camera_poses(np.random.default_rng(1), 6)
    mesh = trimesh.util.concatenate(
        [
            tray_mesh(),
            primitive_mesh({"type": "box", "size": [0.06, 0.06, 0.06]}, 0.01).apply_translation([0, 0, 0.04]),
        ]
    )
    depth = render_depth(mesh, E, K, W, H)
    kw = {"voxel": 0.012, "origin": VOLUME_ORIGIN, "shape": (32, 32, 24)}
    frames = (1, 3, 6)
    tsdf, weight = fuse_snapshots(depth, K, E, frames, **kw)
    seen = np.stack(
        [fuse_snapshots(depth[f : f + 1], K, E[f : f + 1], (1,), **kw)[1][0] > 0 for f in range(6)]
    )
    for s, n in enumerate(frames):
        np.testing.assert_array_equal(weight[s], seen[:n].sum(axis=0))
        assert weight[s].max() == n
    again = fuse_snapshots(depth, K, E, frames, **kw)
    assert np.array_equal(again[0], tsdf) and np.array_equal(again[1], weight)
    with pytest.raises(ValueError):
        fuse_snapshots(depth, K, E, (3, 3), **kw)
    with pytest.raises(ValueError):
        fuse_snapshots(depth, K, E, (7,), **kw)
    assert math.isclose(float(tsdf[0][weight[0] == 0].min()), 1.0)


def _dropped_alone(prim: dict) -> tuple[trimesh.Trimesh, dict, np.ndarray]:
    """The whole construction as the scenes stage runs it at the default `speedups` (closed-form
    fall, rasterised views, Box-Muller noise, fusion) on one primitive dropped over the middle
    (no wall to lean on): (its 3 mm analysis mesh, the scene, its pose)."""
    from datagen.geometry.primitives import closed_form_volume
    from datagen.scenes.construct import SceneParams, construct_scene
    from datagen.scenes.drop import SettleParams

    mesh = primitive_mesh(prim, 0.003)
    obj = {
        "key": prim["type"],
        "vertices": mesh.vertices.astype(np.float32),
        "faces": mesh.faces.astype(np.int32),
        "surface": None,
        "parts": [],
        "primitive": prim,
        "mass": 150.0 * closed_form_volume(prim),
        "friction": 1.0,
        "center_mass": np.zeros(3),
    }
    on_floor = SceneParams(settle=SettleParams(drop_xy=0.02))
    scene = construct_scene([obj], np.random.default_rng(4), on_floor, {})
    return mesh, scene, scene["poses"][0]


def _crossings_on_surface(mesh: trimesh.Trimesh, scene: dict, pose: np.ndarray) -> float:
    """The share of the last snapshot's zero crossings near the posed `mesh` that lie within a
    voxel of its true surface or the tray's (the object may lean on a wall; noise lifts floor
    patches)."""
    import open3d as o3d

    posed = mesh.copy().apply_transform(pose)
    points = _zero_crossings(scene["tsdf"][-1].astype(np.float32), scene["weight"][-1])
    near = np.all((points > posed.bounds[0] - 0.01) & (points < posed.bounds[1] + 0.01), axis=1)
    assert near.sum() > 300
    rc = o3d.t.geometry.RaycastingScene()
    for surface in (posed, tray_mesh()):
        rc.add_triangles(
            o3d.core.Tensor(surface.vertices.astype(np.float32)),
            o3d.core.Tensor(surface.faces.astype(np.uint32)),
        )
    dist = rc.compute_distance(o3d.core.Tensor(points[near].astype(np.float32))).numpy()
    return float((dist < VOXEL_SIZE).mean())


def _free_mask_is_fcls(mesh: trimesh.Trimesh, pose: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> None:
    """The scene free mask of pairs (object frame) p1, p2 [N,3] across `mesh` at `pose` is
    python-fcl's verdict on the same poses, over 16 approaches, with both outcomes present."""
    from datagen.grasps.approach import approach0, approach_frames
    from datagen.grasps.collision import collides_fcl
    from datagen.grasps.gripper_file import load_gripper
    from datagen.scenes.labels import fixtures_mesh, object_surface, scene_free_mask, scene_mesh, to_world

    gripper = load_gripper("panda")
    p1, p2 = to_world(pose, p1), to_world(pose, p2)
    a0 = approach0(p2 - p1)
    num = 16
    free = scene_free_mask(
        gripper,
        [(object_surface(mesh.vertices, mesh.faces), pose)],
        p1,
        p2,
        a0,
        np.ones((len(p1), num), bool),
    )
    world = scene_mesh([mesh], pose[None], [fixtures_mesh()])
    frames = approach_frames(p1, p2, a0, num).reshape(-1, 4, 4)
    openings = np.repeat(gripper.opening(np.linalg.norm(p2 - p1, axis=1)), num)
    hit = collides_fcl(gripper, world.vertices, world.faces, frames, openings).reshape(len(p1), num)
    assert not (free & hit).any()  # 0 false-free
    assert free.any() and hit.any()
    np.testing.assert_array_equal(free, ~hit)


def test_a_dropped_box_fuses_at_its_true_faces_and_its_free_mask_is_fcls():
    """A box alone (rendered as its 12 triangles): its zero crossings lie within a voxel of its
    true faces, and the scene free mask of pairs across it is python-fcl's verdict."""
    prim = {"type": "box", "size": [0.04, 0.06, 0.09]}
    mesh, scene, pose = _dropped_alone(prim)
    assert _crossings_on_surface(mesh, scene, pose) >= 0.98
    # pairs across the box through its centre, along each axis, and off-centre
    half = np.asarray(prim["size"]) / 2
    p1, p2 = [], []
    for axis in range(3):
        for offset in (0.0, 0.3, -0.3):
            centre = np.zeros(3)
            centre[(axis + 1) % 3] = offset * half[(axis + 1) % 3]
            a, b = centre.copy(), centre.copy()
            a[axis], b[axis] = -half[axis], half[axis]
            p1.append(a)
            p2.append(b)
    _free_mask_is_fcls(mesh, pose, np.array(p1), np.array(p2))


def test_a_dropped_cylinder_fuses_at_its_true_surface_and_its_free_mask_is_fcls():
    """A cylinder alone (rendered as its side quads and cap fans, `cylinder_surface`): its zero
    crossings lie within a voxel of its true surface, and the scene free mask of pairs across it,
    diameters at three heights and its axis, is python-fcl's verdict."""
    r, h = 0.03, 0.08
    mesh, scene, pose = _dropped_alone({"type": "cylinder", "radius": r, "height": h})
    assert _crossings_on_surface(mesh, scene, pose) >= 0.98
    angles = np.linspace(0.0, np.pi, 6, endpoint=False)
    p1 = [[r * np.cos(t), r * np.sin(t), z] for t in angles for z in (-0.3 * h, 0.0, 0.3 * h)]
    p1 = np.array(p1 + [[0.0, 0.0, -h / 2]])
    p2 = p1 * [-1.0, -1.0, 1.0]
    p2[-1] = [0.0, 0.0, h / 2]
    _free_mask_is_fcls(mesh, pose, p1, p2)
