"""A detected grasp against the true scene (paper §5.1, Table 1): antipodal score (AS) and collisions (CFR).

The truth is the scene's geometry, not its TSDF: the objects' analysis meshes at their settled
poses, the tray and the ground (`datagen.scene_labels.ground_mesh`), world frame, metres.

- AS: along the grasp's closing line (the frame's y axis through its origin), from outside each
  finger — ``as_start_margin`` beyond the pad, ± (opening/2 + margin) from the centre — towards the
  centre, the first true surface of any object within ``as_max_distance`` (exact ray casting, the
  limit of the authors' 1 mm march); AS = |y·n1|·|y·n2| with the hit faces' normals there, 0 where
  a side hits nothing. The report gives its mean (the authors' code) and the share ≥
  ``as_threshold`` (the paper's text).
- CFR: the gripper's part meshes, posed at the grasp with its opening, against the objects, the
  tray and the ground (python-fcl, exact meshes, `datagen.approach.collides_fcl`). A grasp is
  collision-free when it touches none; tray-exempt (the authors' rule) when it touches no object.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np
import open3d as o3d
import trimesh

from datagen.approach import collides_fcl
from datagen.gripper import Gripper
from datagen.scene_labels import ground_mesh
from datagen.schemas import section_defaults
from datagen.tray import tray_mesh

__all__ = ["MetricParams", "TrueScene"]


_DEFAULT = section_defaults("metrics", "eval-manifest")


@dataclass(frozen=True)
class MetricParams:
    """Thresholds of the metrics (m); defaults and meanings: the [metrics] table of
    schemas/eval-manifest.v1.json."""

    as_threshold: float = _DEFAULT["as_threshold"]
    as_start_margin: float = _DEFAULT["as_start_margin"]
    as_max_distance: float = _DEFAULT["as_max_distance"]


@functools.cache
def _fixtures() -> dict[str, trimesh.Trimesh]:
    return {"tray": tray_mesh(), "ground": ground_mesh()}


class TrueScene:
    """The ground truth of a scene: object meshes [K] (object frame) at poses [K,4,4] object → world."""

    def __init__(self, meshes: list[trimesh.Trimesh], poses: np.ndarray):
        self.posed = [mesh.copy().apply_transform(pose) for mesh, pose in zip(meshes, poses, strict=True)]
        self.bounds = np.array([m.bounds for m in self.posed]).reshape(-1, 2, 3)  # world boxes
        self._rays = o3d.t.geometry.RaycastingScene()
        for posed in self.posed:
            self._rays.add_triangles(
                o3d.core.Tensor(np.asarray(posed.vertices, np.float32)),
                o3d.core.Tensor(np.asarray(posed.faces, np.uint32)),
            )
        self.num_objects = len(meshes)

    def antipodal(self, pose: np.ndarray, opening: float, params: MetricParams) -> dict[str, Any]:
        """AS of the grasp frame `pose` [4,4] at `opening` (m): {"as", "contacts" [2,3] (NaN where a
        side hits nothing; side 0 is -y, p1's), "objects" [2] (index hit, -1 none)}."""
        y, centre = pose[:3, 1], pose[:3, 3]
        side = np.array([-1.0, 1.0])
        start = centre + side[:, None] * (opening / 2 + params.as_start_margin) * y
        rays = np.c_[start, -side[:, None] * y].astype(np.float32)
        contacts = np.full((2, 3), np.nan)
        hit_object = np.full(2, -1)
        if self.num_objects == 0:
            return {"as": 0.0, "contacts": contacts, "objects": hit_object}
        hit = self._rays.cast_rays(o3d.core.Tensor(rays), nthreads=1)
        t = hit["t_hit"].numpy().astype(np.float64)
        normals = hit["primitive_normals"].numpy().astype(np.float64)
        ok = np.isfinite(t) & (t <= params.as_max_distance)
        contacts[ok] = start[ok] - (side[ok, None] * t[ok, None]) * y
        hit_object[ok] = hit["geometry_ids"].numpy()[ok]
        value = float(np.prod(np.abs(normals @ y))) if ok.all() else 0.0
        return {"as": value, "contacts": contacts, "objects": hit_object}

    def nearest_object(self, point: np.ndarray) -> tuple[int, float]:
        """(index of the object whose surface is nearest to `point` [3], distance m); (-1, inf) if none."""
        if self.num_objects == 0:
            return -1, float("inf")
        query = o3d.core.Tensor(np.asarray(point, np.float32).reshape(1, 3))
        found = self._rays.compute_closest_points(query, nthreads=1)
        nearest = found["points"].numpy()[0].astype(np.float64)
        return int(found["geometry_ids"].numpy()[0]), float(np.linalg.norm(nearest - point))

    def collisions(self, gripper: Gripper, pose: np.ndarray, opening: float) -> dict[str, bool]:
        """Whether the gripper at grasp frame `pose` [4,4] and `opening` (m) touches the objects,
        the tray, the ground."""
        frames, openings = pose[None], np.array([opening])
        # only the objects whose bounding box meets the gripper's: the others cannot touch it
        corners = [
            trimesh.transform_points(m.vertices, pose @ p) for m, p in gripper.collision_meshes(opening)
        ]
        lo, hi = np.concatenate(corners).min(axis=0), np.concatenate(corners).max(axis=0)
        near = np.all((self.bounds[:, 0] <= hi) & (self.bounds[:, 1] >= lo), axis=1)
        out = {"objects": False}
        if near.any():
            objects = trimesh.util.concatenate([m for m, ok in zip(self.posed, near, strict=True) if ok])
            out["objects"] = bool(collides_fcl(gripper, objects.vertices, objects.faces, frames, openings)[0])
        for name, mesh in _fixtures().items():
            out[name] = bool(collides_fcl(gripper, mesh.vertices, mesh.faces, frames, openings)[0])
        return out
