"""Multi-view TSDF fusion of the scene depth images (docs/design.md §6.4, paper §4 and §5.2).

Volume (world frame, m): x, y ∈ [-0.192, 0.192], z ∈ [0.009, 0.297], voxel 3 mm → 128 × 128 × 96,
stored as arrays indexed [i, j, k] along x, y, z.

Voxel-centre convention (Open3D's): voxel (i, j, k) is the cube origin + [i, i+1] × [j, j+1] ×
[k, k+1] · voxel and its value is sampled at its centre, origin + (i + ½, j + ½, k + ½) · voxel.
So the lowest layer's centres are at z = 0.0105, 0.5 mm above the tray floor (z = 0.01, see
`datagen.geometry.tray`): the floor is not a zero crossing of the volume; objects resting on it are.
Continuous voxel coordinates c = (p - origin) / voxel - ½ put voxel centres at integers.

Values: the truncated signed distance normalised by the truncation, in [-1, 1], positive in free
space in front of a surface, negative behind it (inside); unobserved voxels (weight 0: never in a
view's frustum in front of a surface or within the truncation band behind it) hold 1. Weights
count the frames that updated a voxel (Open3D adds 1 per frame), clipped to 255, uint8.

Fusion is Open3D's `UniformTSDFVolume` (cubic: resolution max(shape), cropped to ``shape``);
each depth pixel updates the voxels that project to it with the projective distance
(depth - voxel z) scaled to the distance along the ray; nearest-pixel lookup.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import trimesh

__all__ = [
    "SNAPSHOT_FRAMES",
    "VOLUME_ORIGIN",
    "VOLUME_SHAPE",
    "VOXEL_SIZE",
    "fit_normals",
    "fuse_snapshots",
    "observed_surface",
    "sample_volume",
    "surface_mesh",
    "voxel_centers",
]

VOXEL_SIZE = 0.003  # m
VOLUME_ORIGIN = (-0.192, -0.192, 0.009)  # m, world position of the volume's minimum corner
VOLUME_SHAPE = (128, 128, 96)
SNAPSHOT_FRAMES = (5, 10, 14, 19)  # fused frames per snapshot (paper §5.2)


def voxel_centers(
    origin: Sequence[float] = VOLUME_ORIGIN, voxel: float = VOXEL_SIZE, shape: Sequence[int] = VOLUME_SHAPE
) -> np.ndarray:
    """World coordinates [X,Y,Z,3] (m) of the voxel centres, origin + (index + ½)·voxel."""
    axes = [np.asarray(origin[a], np.float64) + (np.arange(shape[a]) + 0.5) * voxel for a in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)


def open3d_integration(
    K: np.ndarray,
    image_shape: Sequence[int],
    voxel: float,
    origin: Sequence[float],
    resolution: int,
    truncation: float,
) -> tuple[Any, Any, Callable[[np.ndarray], Any]]:
    """Open3D's pieces for fusing depth images (H, W) = `image_shape` of a camera `K` into a cube
    of `resolution`³ voxels of `voxel` m from `origin`: (UniformTSDFVolume, its
    PinholeCameraIntrinsic, a function making the RGBDImage of one depth frame [H,W] in m)."""
    import open3d as o3d

    H, W = (int(n) for n in image_shape)
    intrinsic = o3d.camera.PinholeCameraIntrinsic(W, H, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    volume = o3d.pipelines.integration.UniformTSDFVolume(
        length=resolution * voxel,
        resolution=resolution,
        sdf_trunc=truncation,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor,
        origin=np.asarray(origin, np.float64).reshape(3, 1),
    )
    blank = o3d.geometry.Image(np.zeros((H, W, 3), np.uint8))  # NoColor volumes ignore it

    def frame(depth: np.ndarray) -> Any:
        return o3d.geometry.RGBDImage.create_from_color_and_depth(
            blank,
            o3d.geometry.Image(np.ascontiguousarray(depth, dtype=np.float32)),
            depth_scale=1.0,
            depth_trunc=np.inf,
            convert_rgb_to_intensity=False,
        )

    return volume, intrinsic, frame


def fuse_snapshots(
    depth: np.ndarray,
    K: np.ndarray,
    extrinsics: np.ndarray,
    snapshot_frames: Sequence[int] = SNAPSHOT_FRAMES,
    *,
    voxel: float = VOXEL_SIZE,
    origin: Sequence[float] = VOLUME_ORIGIN,
    shape: Sequence[int] = VOLUME_SHAPE,
    truncation: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Fuse depth frames 0, 1, 2, ... in order and keep the volume after each snapshot count.

    ``depth [T,H,W]`` (m, camera z, 0 = no return), ``K [3,3]`` (OpenCV pixel-centre
    convention, see `datagen.scenes.cameras`), ``extrinsics [T,4,4]`` camera → world; snapshot s is the
    volume after exactly ``snapshot_frames[s]`` frames (frames 0 .. n-1), strictly increasing,
    each ≤ T. ``truncation`` (m) defaults to 4 voxels.

    Returns ``(tsdf [S,X,Y,Z] float16 in [-1, 1], unobserved = 1; weight [S,X,Y,Z] uint8)``.
    """
    depth = np.asarray(depth, np.float32)
    poses = np.asarray(extrinsics, np.float64)
    frames = [int(n) for n in snapshot_frames]
    if depth.ndim != 3 or poses.shape != (len(depth), 4, 4):
        raise ValueError(f"need depth [T,H,W] and extrinsics [T,4,4], got {depth.shape} and {poses.shape}")
    if not frames or any(b <= a for a, b in zip(frames, frames[1:], strict=False)) or frames[0] < 1:
        raise ValueError(f"snapshot_frames must be strictly increasing and >= 1, got {frames}")
    if frames[-1] > len(depth):
        raise ValueError(f"snapshot after {frames[-1]} frames but only {len(depth)} given")
    trunc = 4.0 * voxel if truncation is None else float(truncation)
    X, Y, Z = (int(n) for n in shape)
    res = max(X, Y, Z)
    K = np.asarray(K, np.float64)
    volume, intrinsic, frame = open3d_integration(K, depth.shape[1:], voxel, origin, res, trunc)
    tsdf = np.empty((len(frames), X, Y, Z), np.float16)
    weight = np.empty((len(frames), X, Y, Z), np.uint8)
    s = 0
    for n in range(frames[-1]):
        volume.integrate(frame(depth[n]), intrinsic, np.linalg.inv(poses[n]))
        if n + 1 == frames[s]:
            # Open3D's linear voxel index is i·res² + j·res + k: C order over (x, y, z).
            grid = np.asarray(volume.extract_volume_tsdf()).reshape(res, res, res, 2)[:X, :Y, :Z]
            # Open3D stores float32 values and extracts them widened: narrowed back exactly, and
            # rounded to float16 from there as from the float64 (at half the cost)
            grid = grid.astype(np.float32)
            w = grid[..., 1]
            tsdf[s] = np.where(w > 0, grid[..., 0], np.float32(1.0)).astype(np.float16)
            weight[s] = np.clip(np.rint(w), 0, 255).astype(np.uint8)
            s += 1
    return tsdf, weight


def _trilinear(
    volumes: Sequence[np.ndarray], points: np.ndarray, origin: Sequence[float], voxel: float
) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """Trilinear samples of same-shaped [X,Y,Z] volumes at world points [N,3].

    Returns (samples [N] per volume, the 8 corner values read [V,N,8], inside-the-box mask [N]);
    points outside the volume's box sample 0.
    """
    shape = np.asarray(volumes[0].shape)
    c = (np.asarray(points, np.float64).reshape(-1, 3) - np.asarray(origin, np.float64)) / voxel
    inside = np.all((c >= 0) & (c <= shape), axis=1)
    c = np.clip(c - 0.5, 0.0, shape - 1.0)  # centres at integers; the outer half voxels clamp
    i0 = np.minimum(np.floor(c).astype(np.int64), np.maximum(shape - 2, 0))
    f = c - i0
    samples, corners = [], []
    for vol in volumes:
        acc = np.zeros(len(c))
        vals = []
        for dx in (0, 1):
            for dy in (0, 1):
                for dz in (0, 1):
                    idx = np.minimum(i0 + [dx, dy, dz], shape - 1)
                    v = vol[idx[:, 0], idx[:, 1], idx[:, 2]].astype(np.float64)
                    wgt = (f[:, 0] if dx else 1 - f[:, 0]) * (f[:, 1] if dy else 1 - f[:, 1])
                    wgt = wgt * (f[:, 2] if dz else 1 - f[:, 2])
                    acc += wgt * v
                    vals.append(v)
        samples.append(np.where(inside, acc, 0.0))
        corners.append(np.stack(vals, axis=1))
    return samples, np.stack(corners), inside


def sample_volume(
    volume: np.ndarray, points: np.ndarray, origin: Sequence[float] = VOLUME_ORIGIN, voxel: float = VOXEL_SIZE
) -> np.ndarray:
    """Trilinear sample [N] of a [X,Y,Z] volume at world points [N,3] (m) (voxel centres at +½).

    Within half a voxel of the volume's faces the nearest centre layer is used (clamped);
    points outside the volume's box read NaN.
    """
    (values,), _, inside = _trilinear([volume], points, origin, voxel)
    return np.where(inside, values, np.nan)


def observed_surface(
    tsdf: np.ndarray,
    weight: np.ndarray,
    points: np.ndarray,
    origin: Sequence[float] = VOLUME_ORIGIN,
    voxel: float = VOXEL_SIZE,
    thresh: float = 0.35,
) -> np.ndarray:
    """Whether world points [N,3] lie on observed surface of one snapshot [X,Y,Z]: bool [N].

    The visibility rule proposed for scene labels (docs/design.md §6.4 "visible ... when both contacts lie
    on observed surface"; paper §4 drops contacts whose signed distance exceeds a threshold):
    a point is on observed surface when it is inside the volume, all 8 voxels its trilinear
    sample reads have weight > 0 (so no unobserved value leaks in), and |tsdf| ≤ ``thresh``
    (normalised units; 0.35 ≈ 1.4 voxels at the default truncation of 4 voxels). A pair is
    visible when both its contacts are. A contact on a face resting on the tray, or hidden
    under another object, reads unobserved (deeper than the truncation behind every visible
    surface) or clearly negative, and fails.
    """
    samples, corners, inside = _trilinear([tsdf, weight], points, origin, voxel)
    seen = np.all(corners[1] > 0, axis=1)
    return inside & seen & (np.abs(samples[0]) <= thresh)


def surface_mesh(
    tsdf: np.ndarray,
    weight: np.ndarray | None,
    origin: Sequence[float] = VOLUME_ORIGIN,
    voxel: float = VOXEL_SIZE,
    *,
    step_size: int = 1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Zero-level surface of one volume [X,Y,Z] by marching cubes (scikit-image): (vertices [V,3]
    world m, faces [F,3], unit normals [V,3] pointing out of the objects, towards positive tsdf).

    Only cubes whose 8 corner voxels were observed (weight > 0; ``weight`` None: all) are meshed,
    so the jump from observed inside (-1) to unobserved (+1) makes no surface. ``step_size``
    voxels per marching-cubes cell. The normals are the mesh's own (angle-weighted normals of the
    faces around each vertex): they follow the facets, a few degrees off a flat face; `fit_normals`
    gives precise ones. Empty arrays when the volume has no zero crossing.
    """
    from skimage.measure import marching_cubes

    vol = np.asarray(tsdf, np.float32)
    observed = np.ones(vol.shape, bool) if weight is None else np.asarray(weight) > 0
    empty = (np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3)))
    if vol.ndim != 3 or min(vol.shape) < 2 or not observed.any():
        return empty
    if not float(vol[observed].min()) < 0.0 < float(vol[observed].max()):
        return empty
    try:
        verts, faces, _, _ = marching_cubes(vol, level=0.0, step_size=step_size)
    except (ValueError, RuntimeError):  # no crossing
        return empty
    # keep the faces of cubes whose 8 corners are observed: a face lies inside its cube, so the
    # floor of its centroid (in units of the step) names the cube's lower corner
    s = max(int(step_size), 1)
    lower = np.floor(verts[faces].mean(axis=1) / s).astype(np.int64) * s
    keep = np.ones(len(faces), bool)
    hi = np.array(vol.shape) - 1
    for corner in np.array(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij")).reshape(3, -1).T:
        idx = np.minimum(lower + s * corner, hi)
        keep &= observed[idx[:, 0], idx[:, 1], idx[:, 2]]
    faces = faces[keep]
    if not len(faces):
        return empty
    used, faces = np.unique(faces, return_inverse=True)
    verts = np.asarray(origin, np.float64) + (verts[used] + 0.5) * voxel
    faces = faces.reshape(-1, 3).astype(np.int64)
    # scikit-image winds the faces counter-clockwise seen from the positive side: outward normals
    normals = np.asarray(trimesh.Trimesh(verts, faces, process=False).vertex_normals, np.float64)
    return verts, faces, normals


def fit_normals(
    tsdf: np.ndarray,
    points_voxel: np.ndarray,
    weight: np.ndarray | None = None,
    *,
    radius: int = 2,
    sigma: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals [N,3] of a volume [X,Y,Z] at points [N,3] in voxel coordinates (voxel
    centres at integers): the gradient of a linear function a + g·(x - p) fitted by weighted least
    squares to the voxels of the (2·radius)³ block around each point, Gaussian weights (``sigma``
    voxels), and a mask [N] of the points with enough voxels (at least 8) for the fit.

    Only voxels that carry a distance count: observed (``weight`` > 0, when given) and not
    clipped (|tsdf| < 0.999), so the never-observed core of an object (+1 right behind its
    surface band) and the clipped free space do not bend the normal, as they bend a central
    difference or a marching-cubes facet (median errors of 6°, up to 20°, on a fused box's faces,
    against about 1° here).
    """
    points_voxel = np.asarray(points_voxel, np.float64).reshape(-1, 3)
    shape = np.asarray(tsdf.shape)
    steps = np.arange(-radius + 1, radius + 1)
    offsets = np.stack(np.meshgrid(steps, steps, steps, indexing="ij"), axis=-1).reshape(-1, 3)
    index = np.floor(points_voxel).astype(np.int64)[:, None, :] + offsets[None]  # [N,M,3]
    inside = np.all((index >= 0) & (index < shape), axis=-1)
    index = np.clip(index, 0, shape - 1)
    values = np.asarray(tsdf)[index[..., 0], index[..., 1], index[..., 2]].astype(np.float64)
    valid = inside & (np.abs(values) < 0.999)
    if weight is not None:
        valid &= np.asarray(weight)[index[..., 0], index[..., 1], index[..., 2]] > 0
    delta = index - points_voxel[:, None, :]
    w = valid * np.exp(-(delta**2).sum(axis=-1) / (2.0 * sigma * sigma))
    design = np.concatenate([np.ones(delta.shape[:2] + (1,)), delta], axis=-1)  # [N,M,4]
    weighted = w[..., None] * design
    # batched matmul: a three-operand einsum is four times slower on these shapes
    normal_matrix = np.swapaxes(weighted, 1, 2) @ design + 1e-9 * np.eye(4)
    rhs = np.einsum("nmi,nm->ni", weighted, values)
    gradient = np.linalg.solve(normal_matrix, rhs[..., None])[:, 1:, 0]
    length = np.linalg.norm(gradient, axis=1, keepdims=True)
    ok = (valid.sum(axis=1) >= 8) & (length[:, 0] > 1e-9)
    return np.divide(gradient, length, out=np.zeros_like(gradient), where=ok[:, None]), ok
