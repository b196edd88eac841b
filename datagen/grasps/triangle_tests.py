"""Triangles of an object's surface against one convex collider of the gripper (`check_tables`),
the last tests of the free mask (`datagen.grasps.free_mask`): every face plane in float32 at once
(`_plane_gap`), and the exact separating-axis test (`_separated`), deepest triangles first until
one per pair and approach touches (`_touching`). Collider frame, metres; a collider may be swept
along z (the approach) over an interval per triangle.
"""

from __future__ import annotations

import numpy as np

from datagen.grasps.check_tables import _Collider
from datagen.grasps.surface_tree import _SLACK, run_heads


def _swept_offsets(offsets: np.ndarray, nz: np.ndarray, zlo: np.ndarray, zhi: np.ndarray) -> np.ndarray:
    """Plane offsets [K,P] of a collider swept along z over [zlo, zhi] [K]: c + max(n_z·lo, n_z·hi)."""
    return offsets[None] + np.maximum(nz[None] * zlo[:, None], nz[None] * zhi[:, None])


def _lowest(triangles: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """[K,P] min over the corners of triangles [K,3,3] of their products with the plane normals
    [P,3]: one matrix product per corner (a stacked [K,3,3] @ [3,P] costs ~4x more)."""
    corners = np.ascontiguousarray(triangles.transpose(1, 0, 2))
    out = corners[0] @ normals.T
    for corner in corners[1:]:
        np.minimum(out, corner @ normals.T, out=out)
    return out


def _separated(
    col: _Collider, triangles: np.ndarray, normals: np.ndarray, zlo: np.ndarray | None, zhi: np.ndarray | None
) -> np.ndarray:
    """[K] bool: triangles [K,3,3] (collider frame) lie beyond one of the collider's face planes, or
    the collider lies wholly on one side of their plane (unit normals [K,3], zero when
    degenerate). `zlo`, `zhi` [K]: the collider swept along z over that interval (None: not)."""
    offsets = col.offsets if zlo is None else _swept_offsets(col.offsets, col.normals[:, 2], zlo, zhi)
    beyond = (_lowest(triangles, col.normals) > offsets + _SLACK).any(1)
    level = (normals * triangles[:, 0]).sum(1)
    support = normals @ col.vertices.T
    low, high = support.min(1), support.max(1)
    if zlo is not None:
        low = low + np.minimum(normals[:, 2] * zlo, normals[:, 2] * zhi)
        high = high + np.maximum(normals[:, 2] * zlo, normals[:, 2] * zhi)
    return beyond | (low > level + _SLACK) | (high < level - _SLACK)


# Triangles per chunk of `_plane_gap` (bounds its [K,P] products).
GAP_CHUNK = 16384


def _plane_gap(
    col: _Collider, triangles: np.ndarray, sweep: tuple[np.ndarray, np.ndarray] | None
) -> np.ndarray:
    """[K] float32: how far float32 triangles [K,3,3] (collider frame) lie beyond the collider's
    face plane that they lie farthest beyond (swept over `sweep`'s (zlo, zhi) [K], or None): the
    likeliest plane's test of the leaf step, made with every plane."""
    out = np.empty(len(triangles), dtype=np.float32)
    for s in range(0, len(triangles), GAP_CHUNK):
        rows = slice(s, s + GAP_CHUNK)
        offsets = col.offsets32[None]
        if sweep is not None:
            offsets = _swept_offsets(col.offsets32, col.normals32[:, 2], sweep[0][rows], sweep[1][rows])
        out[rows] = (_lowest(triangles[rows], col.normals32) - offsets).max(1)
    return out


def _touching(
    col: _Collider,
    triangles: np.ndarray,
    normals: np.ndarray,
    group: np.ndarray,
    depth: np.ndarray,
    sweep: tuple[np.ndarray, np.ndarray] | None,
) -> np.ndarray:
    """[K] bool: the triangle is not separated from the collider (`_separated`; `sweep` its
    (zlo, zhi) [K] or None), tested deepest first in rounds of doubling size per group (a pair and
    approach), until one per group touches."""
    touching = np.zeros(len(triangles), dtype=bool)
    rest = np.lexsort((depth, group))
    head = run_heads(group[rest])
    rank = np.arange(len(rest)) - np.maximum.accumulate(np.where(head, np.arange(len(rest)), 0))
    settled = np.zeros(0, dtype=group.dtype)
    size = 1
    while len(rest):
        now = rank < size
        batch = rest[now]
        batch = batch[~np.isin(group[batch], settled)]
        zlo, zhi = (None, None) if sweep is None else (sweep[0][batch], sweep[1][batch])
        touching[batch] = ~_separated(col, triangles[batch], normals[batch], zlo, zhi)
        settled = np.union1d(settled, group[batch[touching[batch]]])
        rest, rank, size = rest[~now], rank[~now], 2 * size
    return touching
