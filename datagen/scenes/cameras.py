"""Cameras, depth rendering and the depth-sensor noise model of the scenes (docs/design.md §6.4).

Conventions
-----------
- Camera frame: OpenCV, x right, y down, z forward (the viewing direction). A camera pose is the
  4×4 camera → world transform ("extrinsics" in the scene shards); the TSDF fusion takes its
  inverse.
- Pixels: OpenCV, pixel (u, v) = (column, row) has its centre at integer coordinates, so an image
  of W × H pixels spans [-0.5, W - 0.5] × [-0.5, H - 0.5] and the principal point of a centred
  camera is ((W - 1)/2, (H - 1)/2). ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` maps a camera
  point to (u, v) = (fx x/z + cx, fy y/z + cy).
- Depth: the z coordinate of the surface point in the camera frame (not the ray length), metres,
  float32; 0 = no return. On disk: uint16 in 0.1 mm units (`depth_to_uint16`).

Three renderers give the same depth: `render_depth` (the scenes' renderer: the depth at each
pixel centre by rasterising the triangles, `datagen.scenes.raster`), `raycast_depth` (exact ray
casting with Open3D's Embree scene, one ray through each pixel centre; `render_depth` agrees with
it on all but about one pixel in a million, and falls back on it where a face crosses a camera's
plane; the scenes built before the [scenes] key ``speedups`` were ray cast) and
`render_depth_pybullet` (PyBullet's TinyRenderer, with a projection matrix built from K that
accounts for TinyRenderer sampling pixels at integer window coordinates, and its depth buffer
turned back into metric z). On one core, 20 views of 640×480 of a 20-object scene:
rasterised about 0.5 s, ray cast 1.1 s, TinyRenderer 2.7 s (`datagen bench scenes`).
"""

from __future__ import annotations

import math

import numpy as np
import trimesh

from datagen.geometry.raycast import raycasting_scene
from datagen.scenes.raster import rasterize_depth

__all__ = [
    "camera_poses",
    "depth_to_uint16",
    "intrinsics",
    "jittered_fov",
    "kinect_noise",
    "look_at",
    "pixel_ray_axes",
    "pixel_rays",
    "raycast_depth",
    "render_depth",
    "render_depth_pybullet",
    "tiny_renderer_projection",
    "uint16_to_depth",
    "world_rays",
]

DEPTH_UNIT = 1e-4  # m per uint16 step (0.1 mm)
# values per chunk of the depth conversions: their float64 temporaries stay small enough to be
# reused rather than mapped afresh for every set of images
_CHUNK = 1 << 18


# --------------------------------------------------------------------------------------------
# poses and intrinsics


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera → world pose [4,4] of a camera at ``eye`` looking at ``target`` (world, m).

    OpenCV axes: z = unit(target - eye), x = unit(z × up) (image right), y = z × x (image down,
    i.e. world ``up`` points to the top of the image). Looking along ±up, x falls back to world x
    projected off z (for the top view: image right = world +x, image up = world +y).
    """
    eye = np.asarray(eye, np.float64)
    z = np.asarray(target, np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, np.float64))
    if np.linalg.norm(x) < 1e-9:
        x = np.array([1.0, 0.0, 0.0]) - z[0] * z
        if np.linalg.norm(x) < 1e-9:
            x = np.array([0.0, 1.0, 0.0]) - z[1] * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def camera_poses(
    rng: np.random.Generator,
    T: int = 20,
    *,
    top: tuple[float, float, float] = (0.0, 0.0, 0.67),
    radius: tuple[float, float] = (0.5, 0.7),
    polar_deg: tuple[float, float] = (0.0, 45.0),
    target: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """``T`` camera → world poses [T,4,4] (OpenCV axes, m), all looking at ``target``.

    View 0 is at ``top`` looking at the target (straight down by default). Views 1..T-1 sit on a
    sphere around the target: radius ~ U(radius), polar angle from +z ~ U(polar_deg), azimuth
    ~ U(0°, 360°). Draws (vectorised over the T - 1 views, in this order): radii, polar angles,
    azimuths.
    """
    if T < 1:
        raise ValueError(f"T must be >= 1, got {T}")
    tgt = np.asarray(target, np.float64)
    n = T - 1
    r = rng.uniform(radius[0], radius[1], size=n)
    polar = np.radians(rng.uniform(polar_deg[0], polar_deg[1], size=n))
    azim = rng.uniform(0.0, 2.0 * math.pi, size=n)
    out = np.empty((T, 4, 4))
    out[0] = look_at(np.asarray(top, np.float64), tgt)
    for i in range(n):
        sp = math.sin(polar[i])
        direction = np.array([sp * math.cos(azim[i]), sp * math.sin(azim[i]), math.cos(polar[i])])
        out[i + 1] = look_at(tgt + r[i] * direction, tgt)
    return out


def jittered_fov(rng: np.random.Generator, fov_deg: float = 42.0, jitter_deg: float = 1.0) -> float:
    """Per-scene vertical field of view (degrees): ``fov_deg`` + U(-jitter_deg, jitter_deg), one draw."""
    return float(fov_deg + rng.uniform(-jitter_deg, jitter_deg))


def intrinsics(width: int = 640, height: int = 480, fov_deg: float = 42.0) -> np.ndarray:
    """Pinhole K [3,3] of a centred camera with square pixels and vertical field of view ``fov_deg``.

    The field of view spans the image from its top edge to its bottom edge (H pixels):
    fy = (H/2) / tan(fov/2), fx = fy, (cx, cy) = ((W - 1)/2, (H - 1)/2).
    """
    f = 0.5 * height / math.tan(math.radians(fov_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def _as_poses(extrinsics: np.ndarray) -> np.ndarray:
    E = np.asarray(extrinsics, np.float64)
    return E[None] if E.ndim == 2 else E


def _as_mesh(meshes: trimesh.Trimesh | list[trimesh.Trimesh]) -> trimesh.Trimesh:
    if isinstance(meshes, trimesh.Trimesh):
        return meshes
    return trimesh.util.concatenate(list(meshes))


# --------------------------------------------------------------------------------------------
# rendering


def pixel_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Ray directions [H,W,3] through the pixel centres, camera frame, scaled to z = 1."""
    K = np.asarray(K, np.float64)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    x = (u - K[0, 2] - K[0, 1] * (v - K[1, 2]) / K[1, 1]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def pixel_ray_axes(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """`pixel_rays` as three contiguous rows [3,H·W] (x, y, z of every pixel's direction)."""
    return np.ascontiguousarray(pixel_rays(K, width, height).reshape(-1, 3).T)


def world_rays(directions: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Rays [N,6] float32 (origin, direction; world) of a camera at `pose` [4,4] camera → world
    through `directions` [3,N] (`pixel_ray_axes`). Rotated an axis at a time: three times faster
    than an einsum over [N,3], with the same sums."""
    x, y, z = directions
    rays = np.empty((len(x), 6), np.float32)
    rays[:, :3] = pose[:3, 3]
    R = pose[:3, :3]
    for i in range(3):
        rays[:, 3 + i] = R[i, 0] * x + R[i, 1] * y + R[i, 2] * z
    return rays


def render_depth(
    meshes_world: trimesh.Trimesh | list[trimesh.Trimesh],
    extrinsics: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    *,
    cull_back_faces: bool = True,
) -> np.ndarray:
    """Exact depth images [T,H,W] float32 (m, camera z; 0 = no return): the nearest surface at
    each pixel centre, by rasterising the triangles (`datagen.scenes.raster.rasterize_depth`),
    or by ray casting (`raycast_depth`) where a face crosses a camera's plane.

    Inputs as `raycast_depth`'s. ``cull_back_faces`` (skip faces turned away from the camera,
    half the work) needs closed meshes wound outward seen from outside, as the objects stage's
    meshes and the tray are; pass False for open surfaces.
    """
    mesh = _as_mesh(meshes_world)
    depth = rasterize_depth(
        mesh.vertices, mesh.faces, extrinsics, K, width, height, cull_back_faces=cull_back_faces
    )
    return raycast_depth(mesh, extrinsics, K, width, height) if depth is None else depth


def raycast_depth(
    meshes_world: trimesh.Trimesh | list[trimesh.Trimesh],
    extrinsics: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
) -> np.ndarray:
    """Exact depth images [T,H,W] float32 (m, camera z; 0 = no return) by ray casting: the
    renderer of the scenes built before the [scenes] key ``speedups`` (its value 0, which
    `regenerate` of their records repeats), and `render_depth`'s where a face crosses a camera
    plane.

    ``meshes_world``: the whole scene (objects and tray) in the world frame, one mesh or a list;
    ``extrinsics``: [T,4,4] or [4,4] camera → world (OpenCV axes). One ray per pixel centre;
    the ray direction has unit z in the camera frame, so Open3D's hit parameter t (in units of the
    direction's length) is the depth z itself.
    """
    import open3d as o3d

    mesh = _as_mesh(meshes_world)
    scene = raycasting_scene((mesh.vertices, mesh.faces))
    directions = pixel_ray_axes(K, width, height)
    poses = _as_poses(extrinsics)
    out = np.zeros((len(poses), height, width), np.float32)
    for t, pose in enumerate(poses):
        hit = scene.cast_rays(o3d.core.Tensor(world_rays(directions, pose)))["t_hit"].numpy()
        out[t] = np.where(np.isfinite(hit), hit, 0.0).reshape(height, width)
    return out


def tiny_renderer_projection(K: np.ndarray, width: int, height: int, near: float, far: float) -> np.ndarray:
    """OpenGL projection matrix [4,4] (row-major) that makes TinyRenderer render the camera K.

    TinyRenderer maps NDC to window coordinates as (ndc + 1)·W/2 and samples the triangle at the
    *integer* window coordinates, then flips rows: returned row r is window y = H - 1 - r. So the
    sample of pixel (u, v) is at NDC x = 2u/W - 1, y = 1 - 2(v + 1)/H, and matching
    u = fx x/z + cx, v = fy y/z + cy (camera z = -z_gl, y = -y_gl) gives the third column below.
    (A standard OpenGL rasteriser samples at +0.5 and would need 1 - 2(cx + 0.5)/W instead: the
    half-pixel difference is what makes a naive computeProjectionMatrixFOV disagree with the
    ray caster at every edge.) The depth rows are the usual ones, so metric z is
    far·near / (far - (far - near)·d) for the depth buffer value d.
    """
    K = np.asarray(K, np.float64)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * fx / width
    P[0, 1] = -2.0 * K[0, 1] / width
    P[0, 2] = 1.0 - 2.0 * cx / width
    P[1, 1] = 2.0 * fy / height
    P[1, 2] = 2.0 * (cy + 1.0) / height - 1.0
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = -1.0
    return P


_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV camera axes → OpenGL camera axes


def render_depth_pybullet(
    meshes_world: trimesh.Trimesh | list[trimesh.Trimesh],
    extrinsics: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    *,
    near: float = 0.05,
    far: float = 3.0,
    max_triangles_per_shape: int = 50_000,
) -> np.ndarray:
    """Depth images [T,H,W] float32 (m, camera z; 0 = no return) from PyBullet's TinyRenderer.

    Same inputs as `raycast_depth`. The scene becomes static visual-only bodies in a private
    DIRECT client (split into shapes of at most ``max_triangles_per_shape`` triangles); each view
    is rendered with `tiny_renderer_projection` and the OpenCV → OpenGL view matrix. Depth beyond
    ``far`` or nearer than ``near`` is no return.
    """
    from datagen.quiet import import_pybullet

    pb = import_pybullet()
    mesh = _as_mesh(meshes_world)
    verts = np.asarray(mesh.vertices, np.float64)
    faces = np.asarray(mesh.faces, np.int64)
    poses = _as_poses(extrinsics)
    proj = tiny_renderer_projection(K, width, height, near, far).T.reshape(-1).tolist()  # column-major
    out = np.zeros((len(poses), height, width), np.float32)
    cid = pb.connect(pb.DIRECT)
    try:
        for start in range(0, len(faces), max_triangles_per_shape):
            chunk = faces[start : start + max_triangles_per_shape]
            used, inverse = np.unique(chunk.reshape(-1), return_inverse=True)
            shape = pb.createVisualShape(
                pb.GEOM_MESH,
                vertices=verts[used].tolist(),
                indices=inverse.astype(np.int64).tolist(),
                physicsClientId=cid,
            )
            if shape < 0:
                raise RuntimeError("PyBullet refused a visual mesh")
            pb.createMultiBody(baseMass=0.0, baseVisualShapeIndex=shape, physicsClientId=cid)
        for t, pose in enumerate(poses):
            view = (_CV_TO_GL @ np.linalg.inv(pose)).T.reshape(-1).tolist()  # world → GL camera
            _, _, _, d, _ = pb.getCameraImage(
                width,
                height,
                viewMatrix=view,
                projectionMatrix=proj,
                renderer=pb.ER_TINY_RENDERER,
                flags=pb.ER_NO_SEGMENTATION_MASK,
                shadow=0,
                physicsClientId=cid,
            )
            d = np.asarray(d, np.float64).reshape(height, width)
            z = far * near / (far - (far - near) * d)
            out[t] = np.where(d < 1.0 - 1e-7, z, 0.0).astype(np.float32)
    finally:
        pb.disconnect(physicsClientId=cid)
    return out


# --------------------------------------------------------------------------------------------
# sensor noise and storage


def _differences(d: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """(D, S) [H,W] along `axis` (1: u, 0: v) of a depth image [H,W]: with p = d·r the
    back-projected points (r = `pixel_rays`, linear in u and v), the central difference of p is
    p[+1] - p[-1] = D·r + S·∂r, for D = d[+1] - d[-1] and S = d[+1] + d[-1]; at the borders the
    one-sided difference is D = d[1] - d[0], S = d[1] (first) and D = d[-1] - d[-2], S = d[-2]
    (last)."""
    d = np.moveaxis(d, axis, 1)
    D, S = np.empty_like(d), np.empty_like(d)
    np.subtract(d[:, 2:], d[:, :-2], out=D[:, 1:-1])
    np.add(d[:, 2:], d[:, :-2], out=S[:, 1:-1])
    D[:, 0], S[:, 0] = d[:, 1] - d[:, 0], d[:, 1]
    D[:, -1], S[:, -1] = d[:, -1] - d[:, -2], d[:, -2]
    return np.moveaxis(D, 1, axis), np.moveaxis(S, 1, axis)


def _grazing_cos(depth: np.ndarray, K: np.ndarray, ray_length: np.ndarray) -> np.ndarray:
    """|cos| [H,W] of the angle between the view ray and the surface normal per pixel of a depth
    image [H,W], from its gradients (`_grazing_angle` takes it).

    The normal is the cross product of the central differences of the back-projected points
    p = d·r. With `_differences`' D and S, ∂r/∂u = (1/fx, 0, 0) and ∂r/∂v = (-s/(fx fy), 1/fy,
    0) (s the skew), that product times fx·fy is N = (-fx A, -s A - fy B, (u - cx) A + (v - cy) B
    + C) for A = Du Sv, B = Su Dv, C = Su Sv, and N·r = C: so cos θ = |C| / (|N| |r|), in a third
    of the arithmetic of `_grazing_cos_of_points`. In the dtype of `depth`; `ray_length`: |r| per
    pixel [H,W].
    """
    H, W = depth.shape
    dtype = depth.dtype.type
    du, su = _differences(depth, 1)
    dv, sv = _differences(depth, 0)
    A, B, C = du * sv, su * dv, su * sv
    fx, fy, s = dtype(K[0, 0]), dtype(K[1, 1]), dtype(K[0, 1])
    u = (np.arange(W) - K[0, 2]).astype(dtype)
    v = (np.arange(H) - K[1, 2]).astype(dtype)[:, None]
    nx, ny, nz = fx * A, fy * B + s * A, u * A + v * B + C
    norms = np.sqrt(nx * nx + ny * ny + nz * nz) * ray_length
    return np.abs(C) / np.maximum(norms, dtype(1e-20))


def _grazing_cos_of_points(depth: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """`_grazing_cos` as the scenes built before the [scenes] key ``speedups`` computed it (its
    value 0; their records' `regenerate` repeats it): the cross product of the central
    differences of the back-projected points, written out per component. `rays`: `pixel_rays`
    [H,W,3] in the dtype of `depth`. The same angle but for float rounding."""
    p0, p1, p2 = (rays[..., i] * depth for i in range(3))
    (a0, b0), (a1, b1), (a2, b2) = ((_differences(c, 1)[0], _differences(c, 0)[0]) for c in (p0, p1, p2))
    n0, n1, n2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    norms = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2) * np.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
    return np.abs(n0 * p0 + n1 * p1 + n2 * p2) / np.maximum(norms, depth.dtype.type(1e-20))


def _grazing_angle(depth: np.ndarray, cos: np.ndarray) -> np.ndarray:
    """Angle (rad) [H,W] between the view ray and the surface normal per pixel of a depth image
    [H,W], from its |cos| (`_grazing_cos`); pixels with a missing neighbour count as grazing
    (π/2): they are silhouettes or lie next to holes. In the dtype of `depth`."""
    dtype = depth.dtype.type
    valid = depth > 0
    ok = valid.copy()  # the pixel and its four neighbours (the border's own value stands in)
    ok[:, 1:] &= valid[:, :-1]
    ok[:, :-1] &= valid[:, 1:]
    ok[1:] &= valid[:-1]
    ok[:-1] &= valid[1:]
    angle = np.arccos(np.minimum(cos, dtype(1.0)))
    return np.where(ok, angle, dtype(math.pi / 2))


def _resample(
    depth: np.ndarray, du: np.ndarray, dv: np.ndarray, edge: float, grid: tuple[np.ndarray, np.ndarray]
) -> np.ndarray:
    """Depth read at (u + du, v + dv): bilinear, or the nearest pixel where the four neighbours
    include a hole or span more than ``edge`` metres (no blending across silhouettes).
    `grid`: the pixels' (v, u) coordinates [H,W] each, in the dtype of the result."""
    H, W = depth.shape
    v, u = grid
    us = np.clip(u + du, 0.0, W - 1.0)
    vs = np.clip(v + dv, 0.0, H - 1.0)
    u0 = np.minimum(np.floor(us), W - 2)
    v0 = np.minimum(np.floor(vs), H - 2)
    a, b = us - u0, vs - v0
    flat = depth.ravel()
    i00 = v0.astype(np.int32) * W + u0.astype(np.int32)
    # np.take: the same gathers as indexing, at about half its cost on a 1-D array
    d00, d01, d10, d11 = (np.take(flat, i00 + k) for k in (0, 1, W, W + 1))
    out = (1 - b) * ((1 - a) * d00 + a * d01) + b * ((1 - a) * d10 + a * d11)
    lo = np.minimum(np.minimum(d00, d01), np.minimum(d10, d11))
    hi = np.maximum(np.maximum(d00, d01), np.maximum(d10, d11))
    rough = np.flatnonzero(~((lo > 0) & (hi - lo <= edge)))  # few: silhouettes and holes
    nearest = np.rint(vs.ravel()[rough]).astype(np.int32) * W + np.rint(us.ravel()[rough]).astype(np.int32)
    out.ravel()[rough] = flat[nearest]
    return out


def _standard_normals(uniforms: np.ndarray) -> np.ndarray:
    """Standard normals, as many as `uniforms` [2n] float32 in [0, 1) (Box–Muller: the first n
    set the radii, the last n the angles): twice as fast as NumPy's float32 ziggurat. Their
    magnitude is below sqrt(-2 ln 2⁻²⁴) = 5.77, the float32 uniforms' smallest step."""
    half = len(uniforms) // 2
    radius = np.sqrt(np.float32(-2.0) * np.log1p(-uniforms[:half]))
    angle = np.float32(2.0 * math.pi) * uniforms[half:]
    return np.concatenate([radius * np.cos(angle), radius * np.sin(angle)])


def _box_muller_draws(rng: np.random.Generator, H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    """One image's draws of `kinect_noise`: standard normals [3,H,W] (the two offsets, the axial
    noise) and uniforms [H,W] (the dropout), float32, from 4·H·W uniforms (the first 3·H·W turned
    into the normals by `_standard_normals`)."""
    uniforms = rng.random(4 * H * W, dtype=np.float32)
    return _standard_normals(uniforms[: 3 * H * W]).reshape(3, H, W), uniforms[3 * H * W :].reshape(H, W)


def _ziggurat_draws(rng: np.random.Generator, H: int, W: int) -> tuple[np.ndarray, np.ndarray]:
    """`_box_muller_draws` as the scenes built before the [scenes] key ``speedups`` drew them (its
    value 0; their records' `regenerate` repeats them): NumPy's float32 ziggurat normals, (2,H,W)
    then (H,W), then H·W uniforms."""
    offsets = rng.standard_normal((2, H, W), dtype=np.float32)
    axial = rng.standard_normal((H, W), dtype=np.float32)
    return np.concatenate([offsets, axial[None]]), rng.random((H, W), dtype=np.float32)


def kinect_noise(
    depth: np.ndarray,
    rng: np.random.Generator,
    *,
    K: np.ndarray,
    lateral_px: float = 0.8,
    axial: tuple[float, float, float] = (0.0012, 0.0019, 0.4),
    grazing_deg: float = 80.0,
    grazing_soft_deg: float = 2.0,
    edge: float = 0.02,
    disparity_step_px: float = 0.125,
    baseline: float = 0.075,
    speedups: int = 1,
) -> np.ndarray:
    """Kinect-style noise on depth images [..., H, W] (m, 0 = no return); returns float32, same shape.

    1. Lateral: each pixel reads the clean image at a Gaussian offset (σ = ``lateral_px`` px per
       axis), bilinearly (nearest across holes and depth jumps > ``edge`` m).
    2. Axial: + N(0, σ(z)²) with σ(z) = a + b (z - z0)² m, (a, b, z0) = ``axial``
       (0.0012 + 0.0019 (z - 0.4)², Nguyen et al. 2012).
    3. Dropout at grazing incidence: the angle θ between the view ray and the surface normal
       (from the clean depth's gradients) drops a pixel with probability
       sigmoid((θ - ``grazing_deg``) / ``grazing_soft_deg``): certain beyond ~85°, rare below 75°;
       silhouette pixels count as grazing.
    4. Disparity quantisation: a structured-light sensor measures the disparity f·b/z (f: focal
       length of `K` in px, b = ``baseline`` m) in steps of ``disparity_step_px`` (the Kinect v1
       reports 1/8 px), so depth comes in steps of z²·step/(f·b): about 1 mm at 0.6 m with this
       camera. 0 turns it off.

    Draws, image by image: with ``speedups`` (the [scenes] key, 1) 4·H·W float32 uniforms, the
    first 3·H·W turned into the offsets (2, H, W) and the axial noise (H, W) by Box–Muller
    (`_box_muller_draws`), the last H·W the dropout, and θ by `_grazing_cos`; with 0, as scenes
    were built before that key, NumPy's ziggurat normals (`_ziggurat_draws`) and θ by
    `_grazing_cos_of_points` (the same distribution and angle, other draws and roundings; 1.5x the
    CPU). Computed in float32 (7 digits: 0.1 µm at 1 m, far below the 0.1 mm of the stored
    depth), one image at a time.
    """
    frames = np.asarray(depth, np.float32).reshape((-1,) + np.shape(depth)[-2:])
    a, b, z0 = (np.float32(x) for x in axial)
    fb = np.float32(float(K[1, 1]) * baseline / disparity_step_px) if disparity_step_px > 0 else 0
    H, W = frames.shape[1:]
    rays = pixel_rays(K, W, H)
    if speedups >= 1:
        draws, ray_length = _box_muller_draws, np.linalg.norm(rays, axis=-1).astype(np.float32)

        def cos(frame: np.ndarray) -> np.ndarray:
            return _grazing_cos(frame, K, ray_length)
    else:
        draws, rays = _ziggurat_draws, rays.astype(np.float32)

        def cos(frame: np.ndarray) -> np.ndarray:
            return _grazing_cos_of_points(frame, rays)

    grid = np.meshgrid(np.arange(H, dtype=np.float32), np.arange(W, dtype=np.float32), indexing="ij")
    out = np.empty(frames.shape, np.float32)
    for i, frame in enumerate(frames):
        normals, draw = draws(rng, H, W)
        offsets = normals[:2] * np.float32(lateral_px)
        shifted = _resample(frame, offsets[0], offsets[1], edge, grid)
        noisy = shifted + (a + b * (shifted - z0) ** 2) * normals[2]
        if fb:
            with np.errstate(divide="ignore"):  # no return (0) stays 0
                steps = np.rint(fb / noisy)  # disparity in steps
                noisy = np.where(steps > 0, fb / steps, np.float32(0))
        theta = np.degrees(_grazing_angle(frame, cos(frame)))
        p_drop = 1 / (1 + np.exp((np.float32(grazing_deg) - theta) / np.float32(grazing_soft_deg)))
        keep = (shifted > 0) & (frame > 0) & (draw >= p_drop) & (noisy > 0)
        out[i] = np.where(keep, noisy, np.float32(0))
    return out.reshape(np.shape(depth))


def depth_to_uint16(depth: np.ndarray) -> np.ndarray:
    """Depth (m) → uint16 in 0.1 mm units, rounded; 0 = no return (0, negative, NaN); clipped at
    65535 (6.5535 m). In chunks of `_CHUNK` values."""
    d = np.asarray(depth)
    flat, out = d.ravel(), np.empty(d.size, np.uint16)
    for start in range(0, d.size, _CHUNK):
        c = flat[start : start + _CHUNK].astype(np.float64)
        q = np.rint(np.where(np.isfinite(c) & (c > 0), c, 0.0) / DEPTH_UNIT)
        out[start : start + len(c)] = np.clip(q, 0, 65535)
    return out.reshape(d.shape)


def uint16_to_depth(depth_u16: np.ndarray) -> np.ndarray:
    """uint16 in 0.1 mm units → depth float32 (m); 0 stays 0 (no return). In chunks, as
    `depth_to_uint16`."""
    d = np.asarray(depth_u16)
    flat, out = d.ravel(), np.empty(d.size, np.float32)
    for start in range(0, d.size, _CHUNK):
        out[start : start + _CHUNK] = flat[start : start + _CHUNK] * DEPTH_UNIT
    return out.reshape(d.shape)
