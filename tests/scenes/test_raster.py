"""The rasteriser against closed forms and against the ray caster."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from datagen.geometry.primitives import primitive_mesh
from datagen.geometry.tray import FLOOR_Z, tray_mesh
from datagen.scenes.cameras import camera_poses, intrinsics, look_at, pixel_rays, raycast_depth, render_depth
from datagen.scenes.construct import render_surface
from datagen.scenes.raster import rasterize_depth


def _placed(prim: dict, xyz, rot=None) -> trimesh.Trimesh:
    T = np.eye(4)
    if rot is not None:
        T[:3, :3] = rot
    T[:3, 3] = xyz
    return primitive_mesh(prim, 0.003).apply_transform(T)


@pytest.fixture(scope="module")
def scene() -> trimesh.Trimesh:
    """The tray with a box, a sphere, a lying cylinder and a tilted strip on a cube: closed
    meshes of 3 mm triangles, as the scenes render."""
    lying = trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0])[:3, :3]
    tilted = trimesh.transformations.euler_matrix(0.3, 0.5, 0.2)[:3, :3]
    return trimesh.util.concatenate(
        [
            tray_mesh(),
            _placed({"type": "box", "size": [0.05, 0.08, 0.04]}, [0.03, -0.02, FLOOR_Z + 0.02]),
            _placed({"type": "sphere", "radius": 0.03}, [-0.06, 0.05, FLOOR_Z + 0.03]),
            _placed({"type": "cylinder", "radius": 0.02, "height": 0.1}, [0.05, 0.08, FLOOR_Z + 0.02], lying),
            _placed({"type": "box", "size": [0.02, 0.03, 0.15]}, [-0.05, -0.07, FLOOR_Z + 0.04], tilted),
        ]
    )


def test_rasterised_depth_equals_the_ray_casters(scene):
    W, H = 640, 480
    K = intrinsics(W, H, 41.6)
    E = camera_poses(np.random.default_rng(4), 4)
    ours = render_depth(scene, E, K, W, H)
    rays = raycast_depth(scene, E, K, W, H)
    assert ((ours > 0) & (rays > 0)).mean() > 0.9
    close = np.abs(ours - rays) <= 1e-3
    assert close.mean() >= 0.9999
    assert np.median(np.abs(ours - rays)[(ours > 0) & (rays > 0)]) < 1e-6  # the same hits, not nearby ones
    both_sides = rasterize_depth(scene.vertices, scene.faces, E, K, W, H, cull_back_faces=False)
    np.testing.assert_array_equal(both_sides, ours)  # closed meshes: the back faces are never nearest


def test_a_box_on_the_floor_reads_its_top_face_and_the_floor_from_above():
    W, H = 320, 240
    K = intrinsics(W, H, 42.0)
    box = trimesh.creation.box((0.1, 0.06, 0.04))  # 12 large triangles
    box.apply_translation((0.01, -0.02, FLOOR_Z + 0.02))
    E = look_at([0.0, 0.0, 0.6], [0.0, 0.0, 0.0])
    depth = render_depth([tray_mesh(), box], E, K, W, H)[0]
    rays = pixel_rays(K, W, H) @ E[:3, :3].T  # world directions, -1 along z: depth D reaches z = 0.6 - D
    x, y = rays[..., 0] * (0.6 - FLOOR_Z - 0.04), rays[..., 1] * (0.6 - FLOOR_Z - 0.04)
    inside = (np.abs(x - 0.01) < 0.05 - 1e-4) & (np.abs(y + 0.02) < 0.03 - 1e-4)
    assert inside.sum() > 1000
    np.testing.assert_allclose(depth[inside], 0.6 - FLOOR_Z - 0.04, atol=1e-6)
    fx, fy = rays[..., 0] * (0.6 - FLOOR_Z), rays[..., 1] * (0.6 - FLOOR_Z)
    floor = (np.hypot(fx - 0.01, fy + 0.02) > 0.09) & (np.abs(fx) < 0.18) & (np.abs(fy) < 0.18)
    np.testing.assert_allclose(depth[floor], 0.6 - FLOOR_Z, atol=1e-6)


def test_a_tilted_plane_reads_its_closed_form_depth_at_every_covered_pixel():
    W, H = 160, 120
    K = intrinsics(W, H, 42.0)
    t = math.radians(35.0)
    normal = np.array([0.0, math.sin(t), -math.cos(t)])  # camera frame, facing the camera
    u = np.array([1.0, 0.0, 0.0])
    v = np.cross(normal, u)
    centre = np.array([0.0, 0.0, 0.6])
    corners = centre + 0.3 * np.array([-u - v, u - v, u + v, -u + v])
    square = trimesh.Trimesh(corners, [[0, 1, 2], [0, 2, 3]], process=False)  # wound to face the camera
    depth = rasterize_depth(square.vertices, square.faces, np.eye(4), K, W, H, cull_back_faces=False)[0]
    rays = pixel_rays(K, W, H)
    exact = (normal @ centre) / (rays @ normal)
    hit = depth > 0
    assert hit.mean() > 0.5
    np.testing.assert_allclose(depth[hit], exact[hit], rtol=1e-6)
    np.testing.assert_array_equal(
        rasterize_depth(square.vertices, square.faces, np.eye(4), K, W, H)[0], depth
    )
    culled = rasterize_depth(square.vertices, square.faces[:, ::-1], np.eye(4), K, W, H)[0]
    assert not culled.any()  # the same square wound away from the camera shows its back


def test_a_face_through_the_camera_plane_is_ray_cast():
    W, H = 80, 60
    K = intrinsics(W, H, 60.0)
    wall = trimesh.Trimesh(
        [[-1.0, -1.0, -0.5], [1.0, -1.0, -0.5], [0.0, 1.0, 0.8]], [[0, 1, 2]], process=False
    )
    assert rasterize_depth(wall.vertices, wall.faces, np.eye(4), K, W, H, cull_back_faces=False) is None
    depth = render_depth(wall, np.eye(4), K, W, H, cull_back_faces=False)
    np.testing.assert_array_equal(depth, raycast_depth(wall, np.eye(4), K, W, H))
    assert (depth > 0).any()


def test_a_box_renders_the_same_as_its_twelve_triangles():
    # with speedups a box primitive renders as its 12 triangles (render_surface), not its 3 mm analysis grid
    W, H = 320, 240
    K = intrinsics(W, H, 42.0)
    E = camera_poses(np.random.default_rng(9), 3)
    tilted = trimesh.transformations.euler_matrix(0.4, 0.2, 0.9)
    prim = {"type": "box", "size": [0.03, 0.05, 0.12]}
    views = []
    for edge in (0.003, math.inf):
        box = primitive_mesh(prim, edge).apply_transform(tilted)
        box.apply_translation((0.01, 0.02, FLOOR_Z + 0.07))
        views.append(render_depth([tray_mesh(), box], E, K, W, H))
    assert len(primitive_mesh(prim, math.inf).faces) == 12
    assert np.abs(views[0] - views[1]).max() < 1e-6
    # what the scenes render: the triangles with speedups, the analysis mesh without (as before)
    grid = primitive_mesh(prim, 0.003)
    obj = {"vertices": grid.vertices.astype(np.float32), "faces": grid.faces, "primitive": prim}
    assert len(render_surface(obj, grid, 1).faces) == 12 and render_surface(obj, grid, 0) is grid
    assert (
        render_surface(obj, grid, 1).vertices.tolist()
        == primitive_mesh(prim, math.inf).vertices.astype(np.float32).tolist()
    )


def test_a_cylinder_renders_the_same_as_its_side_quads_and_cap_fans():
    # with speedups 2 a cylinder primitive renders as `cylinder_surface` (4 n faces), not its 3 mm
    # analysis mesh: the same planes, so the same depth but for float rounding, from every side
    W, H = 320, 240
    K = intrinsics(W, H, 42.0)
    E = camera_poses(np.random.default_rng(4), 4)
    prim = {"type": "cylinder", "radius": 0.035, "height": 0.09}
    grid = primitive_mesh(prim, 0.003)
    obj = {"vertices": grid.vertices.astype(np.float32), "faces": grid.faces, "primitive": prim}
    analysis = trimesh.Trimesh(obj["vertices"], grid.faces, process=False)
    coarse = render_surface(obj, analysis, 2)
    assert len(coarse.faces) * 30 < len(grid.faces)
    assert render_surface(obj, analysis, 1) is analysis and render_surface(obj, analysis, 0) is analysis
    views = []
    for surface in (analysis, coarse):
        placed = surface.copy().apply_transform(trimesh.transformations.euler_matrix(1.1, 0.3, 0.7))
        placed.apply_translation((0.01, -0.02, FLOOR_Z + 0.06))
        views.append(render_depth([tray_mesh(), placed], E, K, W, H))
    assert ((views[0] > 0) == (views[1] > 0)).all()
    assert np.abs(views[0] - views[1]).max() < 1e-6
    # every view sees the cylinder: hundreds of pixels nearer than the tray alone
    tray = render_depth([tray_mesh()], E, K, W, H)
    assert ((views[1] < tray - 1e-3).sum(axis=(1, 2)) > 500).all()
