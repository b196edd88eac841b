"""The gripper's side of the fast free mask (`datagen.grasps.free_mask`): the convex colliders of the
check (`Gripper.check_entries`), their motion with the grasp width, and their angular tables.

Grasp frame, metres (docs/design.md §3). A collider is the convex hull of a part:

- an ``open`` or ``advance`` entry (the palm, the fingers, every part of a slide gripper), in a
  *canonical pose* (the part at opening 0 with the hand at depth d(0)) moved, for a grasp of
  width w, by a shift along g (exact, `y`) and a depth interval along the approach [zlo, zhi]
  (the hand placed at e - d(w)·a, and a finger's sweep over the closing): the hull swept over
  that interval, whose face planes are the hull's pushed out along the approach, plus the planes
  through its edges parallel to it (`_Collider.swept`);
- a ``closing`` entry (a four-bar's link, the convex hull of its poses from o to w): one static
  collider per bin of widths, the hull of its poses over every width of the bin, its planes
  pushed out by the most its points move between two widths sampled `WIDTH_STEP` apart, so it
  holds every pair's own hull whose width lies in the bin (`_Collider.widths`).

Tables: `datagen.grasps.free_mask` looks each point up in polar tables about the grasp axis (see
its docstring). A translating collider whose depth changes with the width has its widths cut
into bins, each with tables that hold for every width of it: over the union of its depth
intervals there (its inner tables for the one depth every interval is nearest). The exact tests
use the canonical hull with each pair's own motion (or the closing bin's own hull), so the bins
only decide how many candidates reach them.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import trimesh
from scipy.spatial import HalfspaceIntersection

from datagen.grasps.gripper import Gripper
from datagen.grasps.surface_tree import _SLACK, CLUSTER_EDGES, SAMPLE_RADIUS

# Table cell (m) and angular bins per approach step of each level: the clusters', the samples'.
TABLE_CELLS = (2.0e-3, 1.0e-3, 1.0e-3, 5.0e-4)
TABLE_SUBBINS = (4, 8, 8, 16)
# A closing collider (a link, behind the pads) is looked up in coarser tables: as fast as the fine
# ones here, in a sixth of the memory.
CLOSING_CELLS = (2.0e-3, 2.0e-3, 2.0e-3, 1.0e-3)
CLOSING_SUBBINS = (4, 4, 4, 8)
# Widths are sampled this finely (m) to cut bins, and the motion between samples bounded.
WIDTH_STEP = 2.5e-4
# A translating collider's depth may range this far within one bin (m); a closing collider's bins
# are this wide (m of grasp width).
DEPTH_BIN = 3.0e-3
CLOSING_BIN = 2.0e-3


@dataclass(frozen=True, eq=False)
class _AngleTable:
    """Outer and inner angular tables of one collider at one level, for one bin of widths.

    Word (iy, ir, mm) of `outer`/`inner` [ny, nr, M] covers the points with y in y0 + [iy, iy+1)·cell
    and r in [ir, ir+1)·cell (y taken relative to the collider's shift); its bit i covers the
    angular bin ((-i) mod A)·M + mm (bins of 2π/(A·M)). Outer: set if some point of that
    cell × bin lies within the level's margin of the collider. Inner: set only if all of them lie
    inside, deeper than the margin. Border cells are empty, so clipped indices are safe.
    """

    y0: float
    cell: float
    subbins: int
    outer: np.ndarray
    inner: np.ndarray


@dataclass(frozen=True, eq=False)
class _Collider:
    """One convex collider in its canonical pose (grasp frame).

    Face planes n·p ≤ c inside: `normals` [P,3], `offsets` [P] (float64, and float32 copies for the
    traversal); `vertices` [V,3]. `best[ix, iy, iz]`: the plane that the centre of that cell of a
    3 mm grid violates most, the first candidate to separate something there. `entry`: its check
    entry; `slide_y`: the shift per metre of opening of a sliding part (its shift is exactly
    o·slide_y), else None; `moves_z`: its depth changes with the width; `swept`: the planes include
    those through its edges parallel to the approach (it sweeps); `widths`: the grasp widths [lo,
    hi) (m) it stands for (a closing bin's; all for the others); `closing`: a closing bin's.
    """

    normals: np.ndarray
    offsets: np.ndarray
    vertices: np.ndarray
    normals32: np.ndarray
    offsets32: np.ndarray
    grid_origin: np.ndarray
    grid_cell: float
    best: np.ndarray
    entry: int
    slide_y: float | None
    moves_z: bool
    swept: bool
    widths: tuple[float, float] = (-np.inf, np.inf)
    closing: bool = False

    @functools.cached_property
    def y_range(self) -> tuple[np.float32, np.float32]:
        """(lowest, highest) y of the vertices (m, float32): the slab along g it spans."""
        return np.float32(self.vertices[:, 1].min()), np.float32(self.vertices[:, 1].max())

    @functools.cached_property
    def planes32(self) -> np.ndarray:
        """[4, P] float32 rows n_x, n_y, n_z, c of the face planes (contiguous, for gathers)."""
        return np.ascontiguousarray(np.c_[self.normals32, self.offsets32].T)


@dataclass(frozen=True, eq=False)
class _Motion:
    """Each collider's motion for N grasps (float64): `y` [C,N] shift along g, `zlo`, `zhi` [C,N]
    the depth interval along the approach (0 for a closing collider, which stays put)."""

    y: np.ndarray
    zlo: np.ndarray
    zhi: np.ndarray


@dataclass(frozen=True, eq=False)
class GripperTables:
    """Colliders [C], their bins (`edges[c]`: [B+1] widths, m), tables [level][c][bin], and the
    order the traversal takes them in, `groups` (collider indices): the translating ones (the
    palm, the fingers) first, then the closing links, so that a link looks only at approaches
    nothing before it found colliding."""

    colliders: tuple[_Collider, ...]
    edges: tuple[np.ndarray, ...]
    levels: tuple[tuple[tuple[_AngleTable, ...], ...], ...]
    groups: tuple[tuple[int, ...], ...]

    def bins(self, widths: np.ndarray) -> np.ndarray:
        """[C,N] the bin of each collider for grasps of widths [N] (m)."""
        return np.stack(
            [np.clip(np.searchsorted(e, widths, side="right") - 1, 0, len(e) - 2) for e in self.edges]
        )


def _planes(points: np.ndarray, sweep: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(normals [P,3], offsets [P], vertices [V,3]) of the convex hull of `points` [K,3]; with
    `sweep`, also the planes through its edges parallel to z, so that pushing every offset out
    by max(n_z·lo, n_z·hi) gives the hull swept along z over [lo, hi] exactly."""
    hull = trimesh.convex.convex_hull(points)
    planes = np.c_[hull.face_normals, (hull.face_normals * hull.triangles[:, 0]).sum(1)]
    if sweep:
        edges = hull.vertices[hull.edges_unique]
        side = np.cross(edges[:, 1] - edges[:, 0], [0.0, 0.0, 1.0])
        length = np.linalg.norm(side, axis=1)
        side = side[length > 1e-9] / length[length > 1e-9, None]
        side = np.r_[side, -side]
        planes = np.r_[planes, np.c_[side, (side @ hull.vertices.T).max(1)]]
    planes = np.unique(np.round(planes, 9), axis=0)
    return planes[:, :3], planes[:, 3], hull.vertices


def _collider(
    mesh: trimesh.Trimesh,
    pose: np.ndarray,
    entry: int,
    slide_y: float | None = None,
    moves_z: bool = False,
    swept: bool = False,
    points: np.ndarray | None = None,
    grow: float = 0.0,
    widths: tuple[float, float] = (-np.inf, np.inf),
) -> _Collider:
    """The `_Collider` of the hull of `mesh` at its canonical `pose` (or of the grasp-frame
    `points`, its planes pushed out by `grow`, m), with its best-plane grid."""
    if points is None:
        hull = mesh.convex_hull.copy()
        hull.apply_transform(pose)
        normals, offsets, vertices = _planes_of(hull, swept)
    else:
        normals, offsets, vertices = _planes(points, swept)
        if grow > 0:  # the planes pushed out, and the vertices of the polytope they bound
            offsets = offsets + grow
            inside = HalfspaceIntersection(np.c_[normals, -offsets], vertices.mean(0))
            vertices = inside.intersections
    cell = 3.0e-3
    lo = vertices.min(0) - 2 * cell - grow
    shape = np.ceil((vertices.max(0) + 2 * cell + grow - lo) / cell).astype(int)
    index = np.stack(np.meshgrid(*map(np.arange, shape), indexing="ij"), -1).reshape(-1, 3)
    best = np.concatenate(
        [((lo + (chunk + 0.5) * cell) @ normals.T - offsets).argmax(1) for chunk in np.array_split(index, 16)]
    )
    return _Collider(
        normals,
        offsets,
        vertices,
        normals.astype(np.float32),
        offsets.astype(np.float32),
        lo,
        cell,
        best.astype(np.int16).reshape(shape),
        entry,
        slide_y,
        moves_z,
        swept,
        widths,
    )


def _planes_of(hull: trimesh.Trimesh, sweep: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`_planes` of a posed hull mesh (its own faces, as built)."""
    planes = np.c_[hull.face_normals, (hull.face_normals * hull.triangles[:, 0]).sum(1)]
    if sweep:
        n, c, v = _planes(hull.vertices, True)
        planes = np.r_[planes, np.c_[n, c]]
    planes = np.unique(np.round(planes, 9), axis=0)
    return planes[:, :3], planes[:, 3], hull.vertices


def _canonical_poses(gripper: Gripper) -> np.ndarray:
    """[E,4,4] every check entry's part at opening 0, the hand at depth d(0) (grasp frame)."""
    poses = np.stack([gripper.parts[e.part].poses(0.0)[0] for e in gripper.check_entries])
    poses[:, 2, 3] -= gripper.depth(0.0)[0]
    return poses


def collider_motion(gripper: Gripper, colliders: tuple[_Collider, ...], widths: np.ndarray) -> _Motion:
    """Each collider's motion from its canonical pose for grasps of widths [N] (m)."""
    w = np.asarray(widths, dtype=np.float64).reshape(-1)
    canonical = _canonical_poses(gripper)
    n, c = len(w), len(colliders)
    y, zlo, zhi = np.zeros((c, n)), np.zeros((c, n)), np.zeros((c, n))
    entries, opening, depth = gripper.check_entries, gripper.opening(w), gripper.depth(w)
    for i, col in enumerate(colliders):
        entry = entries[col.entry]
        if entry.kind == "closing":
            continue
        part = gripper.parts[entry.part]
        # the part's origin as `Gripper.check_poses` places it (a translation needs no rotation)
        origin = part.positions(opening)
        origin[:, 2] -= depth
        shift = origin - canonical[col.entry, :3, 3]
        sweep = gripper.advance_range(entry.part, w) if entry.kind == "advance" else np.zeros((n, 2))
        # A slide's shift is computed as o·slide_y, not as a difference of positions: exact.
        y[i] = opening * part.slide[1] if part.table_openings is None else shift[:, 1]
        zlo[i] = shift[:, 2] + sweep[:, 0]
        zhi[i] = shift[:, 2] + sweep[:, 1]
    return _Motion(y, zlo, zhi)


@dataclass(frozen=True)
class _Grid:
    """The (y, r) grid of one collider's tables at one level: rows from `y0`, `ny` × `nr` cells of
    `cell`, radii up to `r_max` (m)."""

    y0: float
    ny: int
    nr: int
    cell: float
    r_max: float


def _grid(vertices: np.ndarray, reach: float, cell: float) -> _Grid:
    """The grid covering the points `vertices` [V,3] grown by `reach` (m)."""
    r_max = np.hypot(vertices[:, 0], vertices[:, 2]).max() + reach
    y0 = vertices[:, 1].min() - reach - 2 * cell
    ny = int(np.ceil((vertices[:, 1].max() + reach - y0) / cell)) + 2
    return _Grid(y0, ny, int(np.ceil(r_max / cell)) + 2, cell, r_max)


def _angle_words(
    normals: np.ndarray,
    offsets: np.ndarray,
    grid: _Grid,
    num_approaches: int,
    subbins: int,
    margin: float,
    outer: bool,
) -> np.ndarray:
    """Words [ny, nr, M] of one collider's outer (face planes pushed out by margin) or inner
    (depth ≥ margin) table on `grid`."""
    a, m = num_approaches, subbins
    bins = a * m
    psi = (np.arange(bins) + 0.5) * (2.0 * np.pi / bins)
    cell, ny, nr = grid.cell, grid.ny, grid.nr
    h = np.hypot(cell / 2, grid.r_max * np.pi / bins) + _SLACK
    shift = margin + h if outer else -(margin + h)
    y0 = grid.y0
    y_centres = y0 + (np.arange(ny) + 0.5) * cell
    # On the ray r·(sin ψ, ·, cos ψ) from the axis, plane i holds while r·k_i ≤ b_i.
    k = np.sin(psi)[:, None] * normals[:, 0] + np.cos(psi)[:, None] * normals[:, 2]  # [B,P]
    rising, falling = k > 1e-12, k < -1e-12
    inv_k = np.divide(1.0, k, out=np.zeros_like(k), where=rising | falling).astype(np.float32)
    flat = ~(rising | falling)
    cap_hi = np.where(rising, 0.0, np.inf).astype(np.float32)
    cap_lo = np.where(falling, 0.0, -np.inf).astype(np.float32)
    # Word and bit of each bin (see _AngleTable).
    perm = ((-np.arange(a)) % a)[None, :] * m + np.arange(m)[:, None]
    word_of = np.empty(bins, dtype=np.int64)
    bit_of = np.empty(bins, dtype=np.uint64)
    word_of[perm] = np.arange(m)[:, None]
    bit_of[perm] = np.uint64(1) << np.arange(a, dtype=np.uint64)[None, :]
    r_lo, r_hi = np.empty((ny, bins)), np.empty((ny, bins))
    for start in range(0, ny, 8):
        rows = slice(start, start + 8)
        b = (offsets + shift - y_centres[rows, None] * normals[:, 1]).astype(np.float32)  # [Y,P]
        ratio = b[:, None, :] * inv_k[None]  # [Y,B,P]
        r_hi[rows] = (ratio + cap_hi).min(2)
        r_lo[rows] = (ratio + cap_lo).max(2)
        r_hi[rows][(flat[None] & (b[:, None, :] < 0)).any(2)] = -1.0
    # Float32 rounding (≪ _SLACK) is absorbed on the conservative side of each table.
    if outer:
        r_lo, r_hi = np.maximum(r_lo - _SLACK, 0.0), np.minimum(r_hi + _SLACK, 1.0)
        lo, hi = np.floor(r_lo / cell), np.floor(r_hi / cell)
    else:
        r_lo, r_hi = np.maximum(r_lo, 0.0) + _SLACK, r_hi - _SLACK
        lo, hi = np.ceil(r_lo / cell), np.floor(r_hi / cell) - 1
    lo, hi = np.clip(lo, 0, nr).astype(np.int64), np.clip(hi + 1, 0, nr).astype(np.int64)
    # Each bit is set on one run of radial cells [lo, hi): toggle it at both ends, then prefix-XOR.
    toggles = np.zeros((ny, m, nr + 1), dtype=np.uint64)
    row, col = np.nonzero(lo < hi)
    for end in (lo, hi):
        np.bitwise_xor.at(toggles, (row, word_of[col], end[row, col]), bit_of[col])
    return np.bitwise_xor.accumulate(toggles[..., :nr], axis=2).transpose(0, 2, 1).copy()


def _cut(values: np.ndarray, fits: Callable[[int, int], bool]) -> np.ndarray:
    """Bin edges (indices into the width grid) cutting it greedily into runs where `fits(i, j)`."""
    edges, start = [0], 0
    n = len(values)
    while start < n - 1:
        end = start + 1
        while end + 1 < n and fits(start, end + 1):
            end += 1
        edges.append(end)
        start = end
    return np.asarray(edges)


def _bin_geometry(
    col: _Collider, motion: _Motion, c: int, rows: slice
) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray], float]:
    """The (normals, offsets, vertices) an outer and an inner table of translating collider `c`
    are built from for the grid widths `rows` of one bin, and the margin the inner table adds."""
    n, off, v = col.normals, col.offsets, col.vertices
    if not col.moves_z:
        return (n, off, v), (n, off, v), 0.0
    zlo, zhi = motion.zlo[c, rows], motion.zhi[c, rows]
    # the most either end moves between two neighbouring grid widths (not from one end to the
    # other: that is the sweep, which `lo`, `hi` and `near`, `far` already span)
    slack = float(np.abs(np.diff(np.c_[zlo, zhi], axis=0)).max(initial=0.0)) + _SLACK
    lo, hi = zlo.min() - slack, zhi.max() + slack
    push = np.maximum(n[:, 2] * lo, n[:, 2] * hi)
    outer = (n, off + push, np.r_[v + [0.0, 0.0, lo], v + [0.0, 0.0, hi]])
    # Inner: the depth every interval of the bin is nearest to, and the distance to the farthest.
    near, far = zlo.max(), zhi.min()
    centre = 0.5 * (near + far)
    inner = (n, off + n[:, 2] * centre, v + [0.0, 0.0, centre])
    return outer, inner, max(0.0, 0.5 * (near - far)) + slack


def _width_grid(gripper: Gripper, lo: float = 0.0, hi: float | None = None) -> np.ndarray:
    """Widths from `lo` to `hi` (default the max opening), m, `WIDTH_STEP` apart, both ends in."""
    hi = gripper.max_opening if hi is None else hi
    return np.unique(np.r_[np.arange(lo, hi, WIDTH_STEP), hi])


def _depth_bins(
    motion: _Motion, colliders: tuple[_Collider, ...], grid: np.ndarray
) -> tuple[np.ndarray, ...]:
    """Each translating collider's bin edges over the widths of `grid` (m): runs over which its
    depth interval's ends range at most `DEPTH_BIN`; one bin for the others."""
    edges = []
    for c, col in enumerate(colliders):
        if not col.moves_z:
            edges.append(np.array([-np.inf, np.inf]))
            continue

        def fits(i: int, j: int, c: int = c) -> bool:
            return bool(
                np.ptp(motion.zlo[c, i : j + 1]) <= DEPTH_BIN
                and np.ptp(motion.zhi[c, i : j + 1]) <= DEPTH_BIN
            )

        cuts = _cut(grid, fits)
        edges.append(np.r_[-np.inf, grid[cuts[1:-1]], np.inf])
    return tuple(edges)


def _closing_colliders(gripper: Gripper, entry: int) -> list[_Collider]:
    """A closing entry's static colliders, one per `CLOSING_BIN` of widths: the hull of its
    `check_vertices` over the bin's widths, `WIDTH_STEP` apart, its planes pushed out by the most
    a point moves between two of them (so it holds the hull of any width between)."""
    out = []
    edges = np.r_[np.arange(0.0, gripper.max_opening, CLOSING_BIN), gripper.max_opening]
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        widths = _width_grid(gripper, lo, hi)
        points = gripper.check_vertices(widths, entry)  # [W, V, 3]
        step = float(np.linalg.norm(np.diff(points, axis=0), axis=2).max(initial=0.0))
        bounds = (-np.inf if lo == 0.0 else lo, np.inf if hi == gripper.max_opening else hi)
        out.append(
            replace(
                _collider(None, None, entry, points=points.reshape(-1, 3), grow=step + _SLACK, widths=bounds),
                closing=True,
            )
        )
    return out


@functools.lru_cache(maxsize=8)
def gripper_tables(gripper: Gripper, num_approaches: int) -> GripperTables:
    """The colliders, bins and tables [level][collider][bin] of a gripper for A approaches (once
    per gripper and A)."""
    if not 1 <= num_approaches <= 64:
        raise ValueError(f"num_approaches must be in 1..64 (one 64-bit word per pair), got {num_approaches}")
    canonical = _canonical_poses(gripper)
    translating, closing = [], []
    for c, entry in enumerate(gripper.check_entries):
        part = gripper.parts[entry.part]
        if entry.kind == "closing":
            closing += _closing_colliders(gripper, c)
            continue
        slide_y = float(part.slide[1]) if part.table_openings is None else None
        translating.append(_collider(part.mesh, canonical[c], c, slide_y, swept=entry.kind == "advance"))
    grid = _width_grid(gripper)
    probe = collider_motion(gripper, tuple(translating), grid)
    moves = np.ptp(np.c_[probe.zlo, probe.zhi], axis=1) > 0.0
    translating = [replace(col, moves_z=bool(m)) for col, m in zip(translating, moves, strict=True)]
    colliders = (*translating, *closing)
    motion = collider_motion(gripper, colliders, grid)
    edges = _depth_bins(motion, colliders, grid)
    radii = [edge * np.sqrt(3) / 2 for edge in CLUSTER_EDGES] + [0.0]
    levels = []
    for level, radius in enumerate(radii):
        reach = radius + SAMPLE_RADIUS
        per_collider = []
        for c, col in enumerate(colliders):
            link = gripper.check_entries[col.entry].kind == "closing"
            cell = (CLOSING_CELLS if link else TABLE_CELLS)[level]
            subbins = (CLOSING_SUBBINS if link else TABLE_SUBBINS)[level]
            tables = []
            for lo, hi in zip(edges[c][:-1], edges[c][1:], strict=True):
                rows = np.flatnonzero((grid >= lo) & (grid <= hi))
                (n_out, c_out, v_out), (n_in, c_in, _), grow = _bin_geometry(
                    col, motion, c, slice(rows[0], rows[-1] + 1)
                )
                # the inner geometry lies inside the outer: both tables share the outer's grid
                cells = _grid(v_out, reach, cell)
                outer = _angle_words(n_out, c_out, cells, num_approaches, subbins, reach, True)
                inner = _angle_words(n_in, c_in, cells, num_approaches, subbins, radius + grow, False)
                tables.append(_AngleTable(cells.y0, cell, subbins, outer, inner))
            per_collider.append(tuple(tables))
        levels.append(tuple(per_collider))
    groups = (tuple(range(len(translating))), tuple(range(len(translating), len(colliders))))
    return GripperTables(colliders, edges, tuple(levels), tuple(g for g in groups if g))
