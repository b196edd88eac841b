"""A scene without labels from the objects shards' items: drop the objects into the tray
(PyBullet), render the views, add the depth noise, fuse the TSDF snapshots (paper §4 "Scene
construction", §5.2).

The scenes stage builds its training scenes with it, the evaluator its held-out scenes and the
clutter-removal rounds their views.

`SceneParams.speedups` picks how the same scene model is computed (the [scenes] key `speedups`):
1 rasterises the depth, renders a box primitive as its 12 triangles, draws the noise by
Box-Muller and computes each drop's free fall in closed form; 2 adds a cylinder primitive
rendered as one quad per side section and a fan per cap; 0 is how every scene was built
before the key, which a record made then reads as and `regenerate` must repeat (as it repeats
1 for a record made at 1).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh

from datagen.geometry.primitives import cylinder_surface, primitive_mesh
from datagen.geometry.tray import tray_mesh
from datagen.objects.build import stored_surface
from datagen.objects.decomposition import unpack_parts
from datagen.pipeline.stage import Inputs
from datagen.scenes.cameras import (
    camera_poses,
    depth_to_uint16,
    intrinsics,
    jittered_fov,
    kinect_noise,
    raycast_depth,
    render_depth,
    uint16_to_depth,
)
from datagen.scenes.drop import SettleParams, drop_objects
from datagen.scenes.labels import (
    scene_mesh,
)
from datagen.scenes.tsdf import fuse_snapshots
from datagen.schemas import absent_values, section_defaults, table_values
from datagen.timing import timed

_DEFAULT = section_defaults("scenes")
# what a resolved [scenes] table lacking a key reads as: a record made before the key existed
_ABSENT = absent_values("scenes")


@dataclass(frozen=True)
class SceneParams:
    """How a scene is dropped and observed (m, degrees, pixels): the settle settings, the cameras,
    the depth noise, the TSDF volume and its snapshots. Defaults and meanings: the [scenes] table
    of schemas/manifest.v1.json (an evaluation's [scene] table has the same keys)."""

    num_views: int = _DEFAULT["num_views"]
    width: int = _DEFAULT["width"]
    height: int = _DEFAULT["height"]
    fov_deg: float = _DEFAULT["fov_deg"]
    fov_jitter_deg: float = _DEFAULT["fov_jitter_deg"]
    camera_radius: tuple[float, float] = tuple(_DEFAULT["camera_radius"])
    camera_polar_deg: tuple[float, float] = tuple(_DEFAULT["camera_polar_deg"])
    noise: bool = _DEFAULT["noise"]
    disparity_step_px: float = _DEFAULT["disparity_step_px"]
    stereo_baseline: float = _DEFAULT["stereo_baseline"]
    snapshot_frames: tuple[int, ...] = tuple(_DEFAULT["snapshot_frames"])
    voxel_size: float = _DEFAULT["voxel_size"]
    volume_origin: tuple[float, float, float] = tuple(_DEFAULT["volume_origin"])
    volume_shape: tuple[int, int, int] = tuple(_DEFAULT["volume_shape"])
    truncation_voxels: float = _DEFAULT["truncation_voxels"]
    speedups: int = _DEFAULT["speedups"]
    settle: SettleParams = SettleParams()

    @property
    def truncation(self) -> float:
        """The TSDF truncation distance, m."""
        return self.truncation_voxels * self.voxel_size

    @classmethod
    def from_table(cls, table: dict[str, Any]) -> SceneParams:
        """From a resolved [scenes] table (its other keys are the stage's); a key it lacks that
        changed content when it was added (`speedups`) reads as the behaviour before it."""
        values = {**_ABSENT, **table_values(cls, table)}
        return cls(**{**values, "settle": SettleParams.from_table(table["settle"])})


def scene_object(inputs: Inputs, key: str) -> dict[str, Any]:
    """Object `key` of the objects shards as `drop_objects` takes it (mesh, parts, mass, friction),
    and `surface` (vertices, faces) where the shard stores the surface the views render."""
    item = inputs.get("objects", key)
    ds, attrs = item["datasets"], item["attrs"]
    return {
        "key": key,
        "vertices": ds["vertices"],
        "faces": ds["faces"],
        "surface": stored_surface(ds),
        "parts": unpack_parts(ds["convex_parts/vertices"], ds["convex_parts/offsets"]),
        "primitive": json.loads(attrs["primitive"]) if attrs["primitive"] else None,
        "mass": attrs["mass"],
        "friction": attrs["friction"],
        "center_mass": np.asarray(attrs["center_mass"]),
    }


def construct_scene(
    objects: list[dict[str, Any]], rng: np.random.Generator, p: SceneParams, timings: dict[str, float]
) -> dict[str, Any]:
    """A scene without labels: drop `objects` (in this order) into the tray, render the views,
    add the depth noise, fuse the TSDF snapshots of the stored depth (paper §4, §5.2).

    `objects`: `scene_object` dicts with unique keys; `p`: the drop, cameras, noise, volume and
    snapshots; `rng` is drawn in this order: the
    drop, then `observe_scene`'s draws. `timings` receives the seconds per phase (settle, render,
    noise, fuse). Returns `drop_scene`'s entries and `observe_scene`'s views and volumes.
    """
    dropped = drop_scene(objects, rng, p, timings)
    return {**dropped, **observe_scene(dropped["surfaces"], dropped["poses"], rng, p, timings)}


def drop_scene(
    objects: list[dict[str, Any]], rng: np.random.Generator, p: SceneParams, timings: dict[str, float]
) -> dict[str, Any]:
    """Drop `objects` (in this order) into the tray with `p.settle` (`drop_objects`; each fall
    through empty space in closed form with `p.speedups`).
    Returns the kept objects' `keys` (drop order), `poses` [K,4,4] object → world, analysis
    `meshes` and the `surfaces` the views render (object frame, `render_surface`); `removed` keys
    and `settle_time`; `timings` receives settle."""
    with timed(timings, "settle"):
        settled = drop_objects(objects, rng, settle=p.settle, closed_form_fall=p.speedups >= 1)
    keys, poses = settled["keys"], settled["poses"]
    by_key = {obj["key"]: obj for obj in objects}
    meshes = [trimesh.Trimesh(by_key[k]["vertices"], by_key[k]["faces"], process=False) for k in keys]
    surfaces = [render_surface(by_key[k], mesh, p.speedups) for k, mesh in zip(keys, meshes, strict=True)]
    return {
        "keys": keys,
        "poses": poses,
        "meshes": meshes,
        "surfaces": surfaces,
        "removed": settled["removed"],
        "settle_time": float(settled["settle_time"]),
    }


def render_surface(obj: dict[str, Any], mesh: trimesh.Trimesh, speedups: int) -> trimesh.Trimesh:
    """The surface the views of `scene_object` `obj` render (object frame): the surface its
    objects shard stores in fewer faces, else the same planes as a primitive's analysis mesh in
    fewer triangles, so the same depth but for float rounding: with `speedups` ≥ 1 a box's 12
    triangles (its 3 mm grid was a quarter of a 20-object scene's faces), with ≥ 2 a cylinder's
    `cylinder_surface` (its 3 mm mesh was 84 % of what remained); else its analysis `mesh`."""
    if obj.get("surface") is not None:
        return trimesh.Trimesh(*obj["surface"], process=False)
    kind = (obj.get("primitive") or {}).get("type")
    if speedups >= 1 and kind == "box":
        box = primitive_mesh(obj["primitive"], math.inf)
        vertices = box.vertices.astype(np.asarray(obj["vertices"]).dtype)  # rounded as the stored mesh is
        return trimesh.Trimesh(vertices, box.faces, process=False)
    if speedups >= 2 and kind == "cylinder":
        return cylinder_surface(obj["vertices"])
    return mesh


def observe_scene(
    meshes: list[trimesh.Trimesh],
    poses: np.ndarray,
    rng: np.random.Generator,
    p: SceneParams,
    timings: dict[str, float],
) -> dict[str, Any]:
    """The views of objects `meshes` (object frame; the surfaces to render) at `poses` [K,4,4]
    (object → world) in the tray: camera poses, exact depth, noise, and the TSDF snapshots fused
    from the stored depth.

    `p`: as `construct_scene` takes it (with `p.speedups` the depth is rasterised, `render_depth`,
    else ray cast, `raycast_depth`); `rng` is drawn in this order: the field of view, the camera
    poses, the noise. `timings` receives render, noise, fuse. Returns `fov`, `K` [3,3],
    `extrinsics` [T,4,4], `depth` [T,H,W] uint16 (0.1 mm), `truncation` (m), and `tsdf`,
    `weight` [S,X,Y,Z] (`datagen.scenes.tsdf.fuse_snapshots`).
    """
    fov = jittered_fov(rng, p.fov_deg, p.fov_jitter_deg)
    K = intrinsics(p.width, p.height, fov)
    extrinsics = camera_poses(rng, p.num_views, radius=p.camera_radius, polar_deg=p.camera_polar_deg)
    world = scene_mesh(meshes, poses, [tray_mesh()])
    with timed(timings, "render"):
        render = render_depth if p.speedups >= 1 else raycast_depth
        depth = render(world, extrinsics, K, p.width, p.height)
    with timed(timings, "noise"):
        if p.noise:
            depth = kinect_noise(
                depth,
                rng,
                K=K,
                disparity_step_px=p.disparity_step_px,
                baseline=p.stereo_baseline,
                speedups=p.speedups,
            )
        depth_u2 = depth_to_uint16(depth)
    # Fuse what is stored, so a user re-fusing the stored depth gets the same volumes.
    truncation = p.truncation
    with timed(timings, "fuse"):
        tsdf, weight = fuse_snapshots(
            uint16_to_depth(depth_u2),
            K,
            extrinsics,
            p.snapshot_frames,
            voxel=p.voxel_size,
            origin=p.volume_origin,
            shape=p.volume_shape,
            truncation=truncation,
        )
    return {
        "fov": fov,
        "K": K,
        "extrinsics": extrinsics,
        "depth": depth_u2,
        "truncation": truncation,
        "tsdf": tsdf,
        "weight": weight,
    }
