"""The mask of approaches that leave the open gripper free of an object (`free_mask`), exact against its mesh.

Conventions (docs/design.md §3): g = (p2 - p1)/|p2 - p1|; approach k of A is `approach0` rotated about g
by θ_k = 2πk/A (right-hand rule), a_k = cos θ_k·a0 + sin θ_k·(g × a0); the gripper at approach k
sits in the grasp frame [g × a_k, g, a_k] with origin e = (p1 + p2)/2, open at
`gripper.opening(w)`. Units: metres, radians.

Fast free mask (`free_mask`), exact against the object's real mesh, in three ideas:

- Rotation as a shift. The gripper only turns about the axis (e, g). In cylindrical coordinates
  of the approach-0 frame (y along g, radius r, angle φ from a0 towards g × a0) an object point
  is, for the gripper at approach k, at angle φ - θ_k. Each part's convex hull H (fingers: at
  opening 0, then moved along y) is tabulated once per gripper over axial cells, radial cells
  and angular bins (M per approach step), the bits packed so that one 64-bit lookup rotated by
  φ's bin gives a point's verdict for all A approaches. "Outer" tables: some point of the cell ×
  bin lies within a margin of H. "Inner": all of them lie inside H, deeper than a margin.
- A hierarchy of the surface. Every triangle is cut into n² congruent sub-triangles, n = ⌈R/ρ⌉
  (R: centroid-to-vertex distance), each within ρ of its centroid; the sub-triangles are grouped
  in nested voxels (CLUSTER_EDGES). Each voxel node keeps a flat cylinder holding its
  sub-triangles (centre, normal, radius, half thickness) and a probe (its centroid nearest the
  voxel centre, a point of the surface).
- A traversal that settles approaches early. Per pair, from the coarse nodes down: (0) for a
  collider that moves with the width (a four-bar's fingers, palm and links), a node whose
  cylinder (or sub-triangle) lies beyond the slab of y that H spans is dropped for all
  approaches at once (a turn about g keeps y; tested below a node only where that node was not
  wholly within the slab); (1) all
  approaches at once, the outer table at the node's voxel ball flags candidates, the inner tables
  (at the ball, and at the probe) prove collisions; an approach no node flags is free; (2) per
  approach still open, a node is cleared when the hull's face plane it most likely violates
  (precomputed on a 3 mm grid) separates its cylinder from H, and the probe behind that plane
  deepest is tested exactly inside H; the rest pass to the children. At the sub-triangles the
  same plane test (for a moving collider, then every face plane in float32), then the exact
  separating-axis test (every face plane of H, and the triangle's plane), deepest first until
  one triangle per approach touches. The colliders of a level go in turn, each skipping the
  approaches those before it proved colliding.

Why an approach is never called free where python-fcl finds a collision (fcl reports a crossing
of the two surfaces; a point q of it lies on a sub-triangle T and in some part's hull H):

1. Balls: q is within ρ of T's centroid and within ρ + R_L of the voxel centre above it at level
   L (R_L: the voxel's half diagonal), the outer margin of that level's table.
2. Cells: a point in a cell × bin is within h = √((cell/2)² + (r_max·δ/2)²) of the ray from the
   axis at the cell's centre y and the bin's centre angle, at the same radius (δ: bin width,
   r_max: the table's radius). The outer table stores the radii of that ray inside H with its face
   planes pushed out by margin + h (a superset of H grown by that distance), rounded out to
   whole radial cells. θ_k is a whole number of bins, so the bin of φ - θ_k is φ's bin shifted
   by k·M, exactly. So every node above T flags approach k.
3. Clearing a node for approach k needs a plane with the node's whole cylinder on the far side
   and H on the near side: a proof that none of its sub-triangles touches H (the slab's planes
   y = const are such planes at every approach). Approach k is free
   only when every node that flags it is cleared, down to T itself, which is cleared only by a
   separating axis (exact).

An approach is called colliding only with a witness: a surface point inside a part's hull (for a
closed surface and a convex part, the surfaces then cross) or a triangle that no tested axis
separates. So the approaches called colliding that fcl finds free are those separated only by an
edge × edge axis, within _SLACK of touching, or with the object wholly inside a part. The parts
are their convex hulls (for the Panda the hulls and the meshes differ by < 0.01 % in volume).
Points of the object between the open fingers count only where they reach a part, as any other.

Reference: `collides_fcl` / `free_mask_fcl` test the gripper meshes against the object's full BVH
with python-fcl, one pose at a time.
"""

from __future__ import annotations

import numpy as np

from datagen.grasps.approach import unit_axes
from datagen.grasps.check_tables import GripperTables, _AngleTable, _Collider, collider_motion, gripper_tables
from datagen.grasps.gripper import Gripper
from datagen.grasps.surface_tree import (
    _SLACK,
    Surface,
    _Level,
    float32_columns,
    prepare_surface,
    run_heads,
)
from datagen.grasps.triangle_tests import _plane_gap, _swept_offsets, _touching

# The traversal starts at the finest cluster level with at most this many nodes (every pair meets
# every node of its first level).
TOP_NODES = 400
# Pairs per block of the traversal (bounds its memory).
PAIR_BLOCK = 256


def prepare_gripper(gripper: Gripper, num_approaches: int = 64) -> None:
    """Build the gripper's tables for A approaches now (`free_mask` builds them on first use, ~1 s
    for the Panda, then keeps them for the process)."""
    gripper_tables(gripper, num_approaches)


def _or_sorted(pair: np.ndarray, words: np.ndarray, n: int) -> np.ndarray:
    """OR of words grouped by a non-decreasing pair index into [n] uint64."""
    out = np.zeros(n, dtype=np.uint64)
    if len(pair):
        head = np.flatnonzero(run_heads(pair))
        out[pair[head]] = np.bitwise_or.reduceat(words, head)
    return out


def _expand(first: np.ndarray, node: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Children of nodes: (index into `node` of each child's parent, child index), parent-major."""
    count = first[node + 1] - first[node]
    parent = np.repeat(np.arange(len(node)), count)
    offset = np.cumsum(count) - count
    return parent, np.arange(count.sum()) - np.repeat(offset - first[node], count)


def _set_bits(words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(index, bit) of every set bit of uint64 words."""
    index = np.flatnonzero(words)  # a zero word has no lowest bit (it would give bit 64)
    words, out_i, out_k = words[index], [], []
    while len(words):
        low = words & (~words + np.uint64(1))
        out_i.append(index)
        out_k.append(np.bitwise_count(low - np.uint64(1)).astype(np.int64))
        words = words ^ low
        keep = words != 0
        index, words = index[keep], words[keep]
    if not out_i:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return np.concatenate(out_i), np.concatenate(out_k)


def _bit_or(index: np.ndarray, bit: np.ndarray, n: int) -> np.ndarray:
    """[n] uint64 with bit `bit` set in word `index` for each entry."""
    out = np.zeros(n, dtype=np.uint64)
    np.bitwise_or.at(out, index, np.uint64(1) << bit.astype(np.uint64))
    return out


def _guess(col: _Collider, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Index of the face plane that points (x, y, z) (collider frame) most likely violate most."""
    index = np.zeros(len(x), dtype=np.int32)
    for coord, lo, size in zip((x, y, z), col.grid_origin, col.best.shape, strict=True):
        # clamped before the truncation, in float32: the same cells as clamping after it
        cell = (coord - np.float32(lo)) * np.float32(1.0 / col.grid_cell)
        np.minimum(np.maximum(cell, 0, out=cell), size - 1, out=cell)
        index = index * size + cell.astype(np.int32)
    return np.take(col.best.ravel(), index)


def _plane(col: _Collider, index: np.ndarray) -> tuple[np.ndarray, ...]:
    """(n_x, n_y, n_z, c) float32 of the collider's face planes `index`."""
    return tuple(np.take(row, index) for row in col.planes32)


def _lookup(
    table: _AngleTable, x: np.ndarray, y: np.ndarray, z: np.ndarray, a: int
) -> tuple[np.ndarray, np.ndarray]:
    """Outer and inner approach bits [K] of points (x, y, z) [K] in approach-0 axes, e at the
    origin, y already taken relative to the collider."""
    ny, nr, m = table.outer.shape
    bins = a * m
    phi_bin = (np.floor(np.arctan2(x, z) * np.float32(bins / (2 * np.pi))).astype(np.int64)) % bins
    iy = np.clip(
        np.floor((y - np.float32(table.y0)) * np.float32(1 / table.cell)).astype(np.int64), 0, ny - 1
    )
    ir = np.minimum((np.hypot(x, z) * np.float32(1 / table.cell)).astype(np.int64), nr - 1)
    index = (iy * nr + ir) * m + phi_bin % m
    turn = (phi_bin // m).astype(np.uint64)
    back = (np.uint64(a) - turn) % np.uint64(a)
    full = np.uint64((1 << a) - 1)
    out = []
    for words in (table.outer, table.inner):
        w = np.take(words, index)
        out.append(((w << turn) | (w >> back)) & full)
    return out[0], out[1]


def _lookup_bins(
    tables: tuple[_AngleTable, ...], bins: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray, a: int
) -> tuple[np.ndarray, np.ndarray]:
    """`_lookup` of points in the table of each one's bin (`bins` [K] into `tables`, non-decreasing:
    the elements are in pair order and a block's pairs in width order)."""
    if len(tables) == 1 or not len(bins) or bins[0] == bins[-1]:
        return _lookup(tables[bins[0] if len(bins) else 0], x, y, z, a)
    outer, inner = np.empty(len(x), np.uint64), np.empty(len(x), np.uint64)
    cuts = np.flatnonzero(np.diff(bins)) + 1
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, len(bins)], strict=True):
        rows = slice(lo, hi)
        outer[rows], inner[rows] = _lookup(tables[bins[lo]], x[rows], y[rows], z[rows], a)
    return outer, inner


class _Frames:
    """A block of pairs: approach-0 axes as float32 columns [9, n] (rows of x0, g, a0), origin
    [3, n] (e in those axes), the pairs' widths [n] (m, non-decreasing), each collider's motion
    (`check_tables._Motion`: its shift along g [C, n], depth interval [C, n]) and bin [C, n], and
    cos, sin of the approach angles [A]."""

    def __init__(
        self, axes: np.ndarray, origin: np.ndarray, widths: np.ndarray, motion, bins: np.ndarray, a: int
    ):
        self.axes = float32_columns(axes)
        self.origin = float32_columns(origin)
        self.widths = widths
        self.shifts = float32_columns(motion.y.T)
        self.zlo, self.zhi = motion.zlo.astype(np.float32), motion.zhi.astype(np.float32)
        self.bins = bins
        theta = 2.0 * np.pi * np.arange(a) / a
        self.cos, self.sin = np.cos(theta).astype(np.float32), np.sin(theta).astype(np.float32)

    def local(self, pair: np.ndarray, cols: np.ndarray, part: int | None = None) -> list[np.ndarray]:
        """Object-frame columns [3, K] in approach-0 axes: points relative to e with y relative to
        the collider (part given), or directions (part None)."""
        m = np.take(self.axes, pair, axis=1)
        out = [m[3 * i] * cols[0] + m[3 * i + 1] * cols[1] + m[3 * i + 2] * cols[2] for i in range(3)]
        if part is not None:
            out = [o - np.take(self.origin[i], pair) for i, o in enumerate(out)]
            out[1] -= np.take(self.shifts[part], pair)
        return out

    def local_y(self, pair: np.ndarray, cols: np.ndarray, part: int | None = None) -> np.ndarray:
        """The y row of `local`: the same products, the other two left out."""
        m = np.take(self.axes[3:6], pair, axis=1)
        y = m[0] * cols[0] + m[1] * cols[1] + m[2] * cols[2]
        if part is not None:
            y = y - np.take(self.origin[1], pair) - np.take(self.shifts[part], pair)
        return y

    def angles(self, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(cos θ_k, sin θ_k) [K] float32 of approaches k [K], for `turn`."""
        return np.take(self.cos, k), np.take(self.sin, k)

    @staticmethod
    def turn(
        x: np.ndarray, z: np.ndarray, angles: tuple[np.ndarray, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        """(x, z) of approach-0 axes in the axes of approach k (turned by θ_k about y), `angles`
        its (cos, sin) from `angles`."""
        c, s = angles
        return c * x - s * z, s * x + c * z

    def sweep(self, j: int, col: _Collider, pair: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Collider j's depth interval (zlo, zhi) [K] for pairs `pair`, None where it has none."""
        if not col.moves_z:
            return None
        return np.take(self.zlo[j], pair), np.take(self.zhi[j], pair)

    def guess(
        self, col: _Collider, sweep: tuple | None, x: np.ndarray, y: np.ndarray, z: np.ndarray
    ) -> np.ndarray:
        """`_guess` at the middle of the collider's sweep."""
        return _guess(col, x, y, z if sweep is None else z - np.float32(0.5) * (sweep[0] + sweep[1]))


def _sweep_rows(sweep: tuple[np.ndarray, np.ndarray] | None, rows: np.ndarray) -> tuple | None:
    """The depth intervals `sweep` (`_Frames.sweep`) of the entries `rows`; None stays None."""
    return None if sweep is None else (sweep[0][rows], sweep[1][rows])


def _offset(sweep: tuple[np.ndarray, np.ndarray] | None, pz: np.ndarray, po: np.ndarray) -> np.ndarray:
    """Plane offsets `po` [K] of normals' z `pz` [K] for a collider swept over `sweep`."""
    return po if sweep is None else po + np.maximum(pz * sweep[0], pz * sweep[1])


def _top_points(top: _Level, frames: _Frames) -> np.ndarray:
    """Level 0's node centres and probes for every pair, in one product: [n, 3, 2, n0] in each
    pair's approach-0 axes relative to e."""
    n = frames.axes.shape[1]
    n0 = top.centre.shape[1]
    dense = frames.axes.T.reshape(n, 3, 3) @ np.c_[top.centre, top.probe]  # [n, 3, 2·n0]
    return dense.reshape(n, 3, 2, n0) - frames.origin.T[:, :, None, None]


def _cylinder_y(
    level: _Level, frames: _Frames, pair: np.ndarray | slice, node: np.ndarray | slice
) -> tuple[np.ndarray, np.ndarray]:
    """(bottom, top) of the y extent of the nodes' flat cylinders for the pairs (`_Frames.local_y`
    less the collider's shift; [K] for index arrays, or [pairs, nodes] for slices)."""
    dense = isinstance(pair, slice)
    m = frames.axes[3:6, pair]
    c, u = level.disc_centre[:, node], level.disc_normal[:, node]
    if dense:
        m = m[:, :, None]
        c, u, origin = c[:, None], u[:, None], frames.origin[1, pair, None]
    else:
        origin = frames.origin[1, pair]
    cy = m[0] * c[0] + m[1] * c[1] + m[2] * c[2] - origin
    uy = m[0] * u[0] + m[1] * u[1] + m[2] * u[2]
    radius, half = level.disc_size[:, node]
    if dense:
        radius, half = radius[None], half[None]
    # the cylinder's half extent along y: radius·sin + half·|cos| of its normal's angle to y
    extent = radius * np.sqrt(np.maximum(1.0 - uy * uy, 0.0)) + half * np.abs(uy)
    return cy - extent, cy + extent


def _slab_sides(col: _Collider, bottom: np.ndarray, top: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(beyond, within) bool: the y extents [bottom, top] (relative to the collider) lie beyond the
    slab of y that the collider spans by more than _SLACK (a turn about y keeps y: beyond it at
    every approach), or within it (then so does every node below: none of them is beyond). The
    slab is the y range of the collider's vertices; a sweep along z keeps it."""
    low, high = col.y_range
    return (top < low - _SLACK) | (bottom > high + _SLACK), (bottom >= low) & (top <= high)


def _first_elements(
    tables: GripperTables,
    top: _Level,
    dense: np.ndarray,
    frames: _Frames,
    group: tuple[int, ...],
    known: np.ndarray,
) -> list[tuple]:
    """Level 0's elements of the colliders `group`, pair-major: per collider (j, pair, node, bits,
    centre, probe, edge) within reach of its table and, for a collider that moves with the width,
    not beyond its slab (`_slab_sides`); bits the approaches not `known` to collide [n] (None:
    all); edge [K] whether the nodes below need the slab test (not within it; None: no slab)."""
    reach = np.hypot(dense[:, 0, 0], dense[:, 2, 0])
    slab = None
    elements = []
    for j in group:
        # a closing link's bin: only the pairs of its widths, a run of the block (width order)
        first, last = np.searchsorted(frames.widths, tables.colliders[j].widths)
        if first == last:
            continue
        rows = slice(first, last)
        per_bin = tables.levels[0][j]
        bins = frames.bins[j][rows]
        # Only the nodes within the collider's table: outside it no point of theirs is near it.
        y0 = np.array([t.y0 for t in per_bin])[bins][:, None]
        ny = np.array([t.outer.shape[0] * t.cell for t in per_bin])[bins][:, None]
        nr = np.array([t.outer.shape[1] * t.cell for t in per_bin])[bins][:, None]
        y = dense[rows, 1, 0] - frames.shifts[j][rows, None]
        near = (y >= y0) & (y < y0 + ny) & (reach[rows] < nr)
        col = tables.colliders[j]
        within = None
        if col.moves_z or col.closing:
            if slab is None:
                slab = _cylinder_y(top, frames, slice(None), slice(None))
            shift = frames.shifts[j][rows, None]
            beyond, within = _slab_sides(col, slab[0][rows] - shift, slab[1][rows] - shift)
            near &= ~beyond
        pair, node = np.nonzero(near)
        edge = None if within is None else ~within[pair, node]
        pair += first
        centre = [dense[pair, i, 0, node] for i in range(3)]
        probe = [dense[pair, i, 1, node] for i in range(3)]
        centre[1] -= frames.shifts[j][pair]
        probe[1] -= frames.shifts[j][pair]
        bits = None if not known.any() else ~known[pair]
        elements.append((j, pair, node, bits, centre, probe, edge))
    return elements


def _slab_test(
    col: _Collider, level: _Level, frames: _Frames, j: int, pair: np.ndarray, node: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(beyond, within) [K] bool (`_slab_sides`) of the nodes (their flat cylinders, or their
    sub-triangles) and the slab of y that collider j spans: beyond it, a plane separates the node
    from the collider at every approach, tested once for all of them."""
    if level.pieces is not None:
        y = np.stack(
            [
                frames.local_y(pair, np.take(level.pieces[3 * v : 3 * v + 3], node, axis=1), j)
                for v in range(3)
            ]
        )
        return _slab_sides(col, y.min(0), y.max(0))
    bottom, top = _cylinder_y(level, frames, pair, node)
    shift = np.take(frames.shifts[j], pair)
    return _slab_sides(col, bottom - shift, top - shift)


def _table_step(
    tables: GripperTables, depth: int, level: _Level, elements: list, frames: _Frames, a: int
) -> tuple[list, np.ndarray, np.ndarray]:
    """Step 1 at one level, all approaches at once: the outer tables at each element's node flag
    candidates, the inner tables (at the node, and for clusters at its probe) prove collisions.
    Returns per collider (j, pair, node, outer bits, edge), and the flagged and proven bits [n].
    A collider that moves with the width drops the nodes beyond its slab first (`_slab_test`,
    made at level 0 by `_first_elements`, below it only where the node above was not within)."""
    n = frames.axes.shape[1]
    leaf = level.pieces is not None
    sure, flagged = np.zeros(n, dtype=np.uint64), np.zeros(n, dtype=np.uint64)
    found = []
    for j, pair, node, bits, centre, probe, edge in elements:
        col = tables.colliders[j]
        if edge is not None and centre is None:
            test = np.flatnonzero(edge)
            beyond, within = _slab_test(col, level, frames, j, pair[test], node[test])
            edge = np.zeros(len(pair), dtype=bool)
            edge[test] = ~within
            near = np.ones(len(pair), dtype=bool)
            near[test[beyond]] = False
            pair, node, edge = pair[near], node[near], edge[near]
            bits = None if bits is None else bits[near]
        if not len(pair):
            continue
        if centre is None:
            centre = frames.local(pair, np.take(level.centre, node, axis=1), j)
            probe = None if leaf else frames.local(pair, np.take(level.probe, node, axis=1), j)
        bins = frames.bins[j][pair]
        outer, inner = _lookup_bins(tables.levels[depth][j], bins, *centre, a)
        if bits is not None:
            outer &= bits
        if not leaf:
            inner |= _lookup_bins(tables.levels[-1][j], bins, *probe, a)[1]
        sure |= _or_sorted(pair, inner & outer, n)
        flagged |= _or_sorted(pair, outer, n)
        found.append((j, pair, node, outer, edge))
    return found, flagged, sure


def _leaf_step(
    col: _Collider,
    j: int,
    level: _Level,
    frames: _Frames,
    pair: np.ndarray,
    node: np.ndarray,
    bits: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Step 2 at the sub-triangles, approach by approach: the face plane each most likely
    violates, then the exact separating-axis test, deepest first. Returns (pair, approach) of the
    touching ones."""
    e, k = _set_bits(bits)
    pe = pair[e]
    sweep = frames.sweep(j, col, pe)
    angles = frames.angles(k)
    corners = []
    for v in range(3):
        x, y, z = frames.local(pair, np.take(level.pieces[3 * v : 3 * v + 3], node, axis=1), j)
        x, z = frames.turn(x[e], z[e], angles)
        corners.append((x, y[e], z))
    plane = frames.guess(col, sweep, *(sum(c[i] for c in corners) / np.float32(3) for i in range(3)))
    px, py, pz, po = _plane(col, plane)
    gap = np.min([px * x + py * y + pz * z for x, y, z in corners], axis=0) - _offset(sweep, pz, po)
    rest = np.flatnonzero(~(gap > _SLACK))
    tri = np.stack([np.stack(c, -1)[rest] for c in corners], 1)
    if col.moves_z or col.closing:
        # The likeliest plane misses often here (a link's many planes, a finger's sweep, a pad
        # hovering over a face): every face plane in float32 first, cheaper than the exact test.
        apart = _plane_gap(col, tri, _sweep_rows(sweep, rest)) > _SLACK
        rest, tri = rest[~apart], tri[~apart]
    group = pe[rest] * len(frames.cos) + k[rest]
    ux, uy, uz = frames.local(pair, np.take(level.normals, node, axis=1))
    ux, uz = frames.turn(ux[e[rest]], uz[e[rest]], (angles[0][rest], angles[1][rest]))
    u = [ux, uy[e[rest]], uz]
    tri_sweep = _sweep_rows(sweep, rest)
    hit = rest[_touching(col, tri, np.stack(u, -1), group, gap[rest], tri_sweep)]
    return pe[hit], k[hit]


def _cluster_step(
    col: _Collider,
    j: int,
    level: _Level,
    frames: _Frames,
    pair: np.ndarray,
    node: np.ndarray,
    bits: np.ndarray,
    sure: np.ndarray,
    edge: np.ndarray | None,
) -> tuple[tuple, np.ndarray]:
    """Step 2 at a cluster level, approach by approach: clear a node whose flat cylinder the face
    plane it most likely violates separates from the collider; of the rest, the probe deepest
    behind its likely plane is tested inside it (a witness, ORed into `sure` [n]). Returns the
    children to visit (an element of `_table_step`: their pair, node, bits and `edge`, the
    parent's) and `sure`."""
    n = frames.axes.shape[1]
    e, k = _set_bits(bits)
    pe = pair[e]
    sweep = frames.sweep(j, col, pe)
    cx, cy, cz = frames.local(pair, np.take(level.disc_centre, node, axis=1), j)
    ux, uy, uz = frames.local(pair, np.take(level.disc_normal, node, axis=1))
    angles = frames.angles(k)
    cx, cz = frames.turn(cx[e], cz[e], angles)
    ux, uz = frames.turn(ux[e], uz[e], angles)
    cy, uy = cy[e], uy[e]
    px, py, pz, po = _plane(col, frames.guess(col, sweep, cx, cy, cz))
    # The cylinder's lowest point along the plane normal: radius·sin + half·|cos|.
    along = np.abs(px * ux + py * uy + pz * uz)
    radius, half = np.take(level.disc_size, node[e], axis=1)
    gap = px * cx + py * cy + pz * cz - _offset(sweep, pz, po)
    gap -= radius * np.sqrt(np.maximum(1.0 - along * along, 0.0)) + half * along
    rest = np.flatnonzero(~(gap > _SLACK))
    group = pe[rest] * len(frames.cos) + k[rest]
    # Witnesses: per open (pair, approach), the probe deepest behind its likely plane; is it
    # inside the collider?
    qx, qy, qz = frames.local(pair, np.take(level.probe, node, axis=1), j)
    qx, qz = frames.turn(qx[e[rest]], qz[e[rest]], (angles[0][rest], angles[1][rest]))
    qy = qy[e[rest]]
    rest_sweep = _sweep_rows(sweep, rest)
    px, py, pz, po = _plane(col, frames.guess(col, rest_sweep, qx, qy, qz))
    behind = px * qx + py * qy + pz * qz - _offset(rest_sweep, pz, po)
    pick = np.flatnonzero(behind < -_SLACK)
    pick = pick[np.lexsort((behind[pick], group[pick]))]
    pick = pick[run_heads(group[pick])]
    probe = np.stack([qx[pick], qy[pick], qz[pick]], -1)
    offsets = col.offsets32[None]
    if rest_sweep is not None:
        offsets = _swept_offsets(col.offsets32, col.normals32[:, 2], rest_sweep[0][pick], rest_sweep[1][pick])
    inside = (probe @ col.normals32.T - offsets).max(1) < -_SLACK
    sure |= _bit_or(pe[rest[pick[inside]]], k[rest[pick[inside]]], n)
    # the bits no plane cleared (most are: fewer to set than to clear), less the proven ones
    bits = _bit_or(e[rest], k[rest], len(bits)) & ~sure[pair]
    keep = np.flatnonzero(bits)
    parent, child = _expand(level.first, node[keep])
    edge = None if edge is None else edge[keep][parent]
    return (j, pair[keep][parent], child, bits[keep][parent], None, None, edge), sure


def _collisions(tables: GripperTables, levels: tuple[_Level, ...], frames: _Frames, a: int) -> np.ndarray:
    """[n] uint64: bit k set where the gripper at approach k touches the object (see module doc).

    The colliders go group by group (`GripperTables.groups`): a group looks only at the
    approaches that the groups before it left free. float32 throughout: coordinates are centred
    on the object and within ~0.3 m, so rounding stays far below _SLACK.
    """
    n = frames.axes.shape[1]
    sure = np.zeros(n, dtype=np.uint64)
    dense = _top_points(levels[0], frames)
    for group in tables.groups:
        elements = _first_elements(tables, levels[0], dense, frames, group, sure)
        for depth, level in enumerate(levels):
            found, flagged, proven = _table_step(tables, depth, level, elements, frames, a)
            sure |= proven
            elements = []
            for j, pair, node, outer, edge in found:
                col = tables.colliders[j]
                # the approaches a collider before it settled are skipped (`sure` only grows)
                bits = outer & (flagged & ~sure)[pair]
                keep = np.flatnonzero(bits)
                if not len(keep):
                    continue
                if level.pieces is not None:
                    hit_pair, hit_k = _leaf_step(col, j, level, frames, pair[keep], node[keep], bits[keep])
                    sure |= _bit_or(hit_pair, hit_k, n)
                else:
                    below = None if edge is None else edge[keep]
                    element, sure = _cluster_step(
                        col, j, level, frames, pair[keep], node[keep], bits[keep], sure, below
                    )
                    elements.append(element)
    return sure


def free_mask(
    gripper: Gripper,
    mesh_vertices: np.ndarray,
    mesh_faces: np.ndarray,
    p1: np.ndarray,
    p2: np.ndarray,
    approach0: np.ndarray,
    num_approaches: int = 64,
) -> np.ndarray:
    """[N,A] bool: the gripper checked for a grasp of width w at approach k (`Gripper.check_poses`:
    open at min(w + margin, max), the closing swept) misses the object mesh.

    Never free where python-fcl finds a collision of the same colliders (see the module
    docstring). Inputs in the object frame (m): mesh [V,3]/[F,3], contacts p1, p2 [N,3], approach0
    [N,3] ⊥ g (made so and unit if it is not quite). Single-threaded numpy; A ≤ 64 (one 64-bit
    word per pair). The gripper's tables are built on the first call for each A (~1 s for the
    Panda) and kept.
    """
    surface = prepare_surface(mesh_vertices, mesh_faces) if len(p1) else None
    return surface_free_mask(gripper, surface, p1, p2, approach0, num_approaches)


def surface_free_mask(
    gripper: Gripper,
    surface: Surface | None,
    p1: np.ndarray,
    p2: np.ndarray,
    approach0: np.ndarray,
    num_approaches: int = 64,
) -> np.ndarray:
    """`free_mask` against a prepared `Surface` (None: an empty mesh); inputs in its frame (m)."""
    tables = gripper_tables(gripper, num_approaches)
    n, a = len(p1), num_approaches
    free = np.ones((n, a), dtype=bool)
    if n == 0 or surface is None:
        return free
    p1 = np.asarray(p1, dtype=np.float64) - surface.centre
    p2 = np.asarray(p2, dtype=np.float64) - surface.centre
    width = np.linalg.norm(p2 - p1, axis=1)
    g, a0 = unit_axes(p2 - p1, approach0)
    if not (np.isfinite(g).all() and np.isfinite(a0).all() and (width > 0).all()):
        raise ValueError("free_mask: every pair needs p1 ≠ p2 and an approach0 not parallel to g")
    levels = surface.levels
    top = max([0] + [i for i, level in enumerate(levels[:-1]) if level.centre.shape[1] <= TOP_NODES])
    levels = levels[top:]
    tables = GripperTables(tables.colliders, tables.edges, tables.levels[top:], tables.groups)
    axes = np.stack([np.cross(g, a0), g, a0], axis=1)
    origin = np.einsum("nij,nj->ni", axes, 0.5 * (p1 + p2))
    # Pairs of similar widths share their blocks, so a block meets few bins of each collider.
    order = np.argsort(width, kind="stable")
    motion = collider_motion(gripper, tables.colliders, width[order])
    bins = tables.bins(width[order])
    for s in range(0, n, PAIR_BLOCK):
        block = slice(s, s + PAIR_BLOCK)
        rows = order[block]
        frames = _Frames(axes[rows], origin[rows], width[rows], _block(motion, block), bins[:, block], a)
        hit = _collisions(tables, levels, frames, a)
        free[rows] = ((hit[:, None] >> np.arange(a, dtype=np.uint64)) & np.uint64(1)) == 0
    return free


def _block(motion, block: slice):
    """The motion of the pairs `block` of a `check_tables._Motion`."""
    return type(motion)(motion.y[:, block], motion.zlo[:, block], motion.zhi[:, block])
