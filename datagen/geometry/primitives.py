"""The paper's primitive training set (Cai et al. 2022, §5), generated deterministically.

Every dimension is in metres and computed from integer micrometres, so values are exact to 1e-6
and identical on every machine. A primitive is a dict in the object frame, centred at the origin:

- ``{"type": "box", "size": [x, y, z]}``: full edge lengths along x, y, z;
- ``{"type": "sphere", "radius": r}``;
- ``{"type": "cylinder", "radius": r, "height": h}``: axis z, caps at z = ±h/2;
- ``{"type": "ellipsoid", "radii": [a, b, c]}``: semi-axes along x, y, z.

Strips and boxes put their longest dimension on z (the cylinder axis convention).
"""

from __future__ import annotations

import math

import numpy as np
import trimesh

__all__ = [
    "FAMILIES",
    "closed_form_volume",
    "cylinder_surface",
    "primitive_extents",
    "primitive_mesh",
    "primitive_table",
    "scale_primitive",
]


def _m(micrometres: int | float) -> float:
    """Integer micrometres -> metres, rounded to 1e-6 so the float is the nearest to the decimal."""
    return round(float(micrometres) / 1e6, 6)


def _cube() -> list[dict]:
    # edges 0.02, 0.03, ..., 0.07
    return [{"type": "box", "size": [_m(20_000 + 10_000 * i)] * 3} for i in range(6)]


def _box() -> list[dict]:
    # (0.02, 0.05, 0.08) * k, k = 1, 1.5, ..., 3; k = (2 + i) / 2 keeps the arithmetic integral
    base = (20_000, 50_000, 80_000)
    return [{"type": "box", "size": [_m(b * (2 + i) // 2) for b in base]} for i in range(5)]


def _strip() -> list[dict]:
    # square-section bar w x w x 4w, w = 0.021 .. 0.060
    out = []
    for i in range(40):
        w = 21_000 + 1_000 * i
        out.append({"type": "box", "size": [_m(w), _m(w), _m(4 * w)]})
    return out


def _thin_strip() -> list[dict]:
    # w = 0.010 .. 0.019 paired with l = 0.08 .. 0.17
    out = []
    for i in range(10):
        w, length = 10_000 + 1_000 * i, 80_000 + 10_000 * i
        out.append({"type": "box", "size": [_m(w), _m(w), _m(length)]})
    return out


def _sphere() -> list[dict]:
    # diameter 0.030 .. 0.059
    return [{"type": "sphere", "radius": _m((30_000 + 1_000 * i) / 2)} for i in range(30)]


def _ellipsoid() -> list[dict]:
    # shortest diameter d x aspect r; diameters (d, d(1+r)/2, d r); aspect r = n / 10
    out = []
    for d in (30_000, 35_000, 40_000, 45_000, 50_000):
        for n in (12, 14, 16, 18, 20):
            diam = (d, d * (10 + n) / 20, d * n / 10)
            out.append({"type": "ellipsoid", "radii": [_m(x / 2) for x in diam]})
    return out


def _thin_cylinder() -> list[dict]:
    # diameter 0.010 .. 0.019 paired with height 0.06 .. 0.15
    out = []
    for i in range(10):
        d, h = 10_000 + 1_000 * i, 60_000 + 10_000 * i
        out.append({"type": "cylinder", "radius": _m(d / 2), "height": _m(h)})
    return out


def _cylinder() -> list[dict]:
    # diameter {0.03, 0.04, 0.05, 0.06} x height 0.04 .. 0.23
    out = []
    for d in (30_000, 40_000, 50_000, 60_000):
        for j in range(20):
            out.append({"type": "cylinder", "radius": _m(d / 2), "height": _m(40_000 + 10_000 * j)})
    return out


_BUILDERS = {
    "cube": _cube,
    "box": _box,
    "strip": _strip,
    "thin_strip": _thin_strip,
    "sphere": _sphere,
    "ellipsoid": _ellipsoid,
    "thin_cylinder": _thin_cylinder,
    "cylinder": _cylinder,
}

#: Number of shapes per family (206 in all), in the table's order.
FAMILIES: dict[str, int] = {name: len(build()) for name, build in _BUILDERS.items()}


def primitive_table(families: list[str] | None = None) -> list[dict]:
    """The primitive set as ``[{"object_id", "family", "primitive"}]`` in family, then index order.

    ``families``: subset of `FAMILIES` (None or [] = all); an unknown name raises ValueError.
    Object ids are ``<family>_<index:03d>``; dimensions in metres.
    """
    wanted = list(FAMILIES) if not families else list(families)
    unknown = [f for f in wanted if f not in _BUILDERS]
    if unknown:
        raise ValueError(f"unknown primitive families {unknown}; valid: {sorted(_BUILDERS)}")
    table = []
    for family in FAMILIES:  # keep the canonical order whatever order was asked
        if family not in wanted:
            continue
        for i, prim in enumerate(_BUILDERS[family]()):
            table.append({"object_id": f"{family}_{i:03d}", "family": family, "primitive": prim})
    return table


def scale_primitive(primitive: dict, scale: float) -> dict:
    """A copy of ``primitive`` with every length multiplied by ``scale`` (rounded to 1e-9 m)."""
    out = dict(primitive)
    for key in ("size", "radii"):
        if key in out:
            out[key] = [round(float(v) * scale, 9) for v in out[key]]
    for key in ("radius", "height"):
        if key in out:
            out[key] = round(float(out[key]) * scale, 9)
    return out


def primitive_extents(primitive: dict) -> np.ndarray:
    """Full extents [3] (m) along the object axes x, y, z."""
    kind = primitive["type"]
    if kind == "box":
        return np.asarray(primitive["size"], dtype=np.float64)
    if kind == "sphere":
        return np.full(3, 2.0 * primitive["radius"])
    if kind == "cylinder":
        d = 2.0 * primitive["radius"]
        return np.array([d, d, primitive["height"]], dtype=np.float64)
    if kind == "ellipsoid":
        return 2.0 * np.asarray(primitive["radii"], dtype=np.float64)
    raise ValueError(f"unknown primitive type {kind!r}")


def closed_form_volume(primitive: dict) -> float:
    """Exact volume (m³) of the ideal shape."""
    kind = primitive["type"]
    if kind == "box":
        return float(np.prod(primitive["size"]))
    if kind == "sphere":
        return 4.0 / 3.0 * math.pi * primitive["radius"] ** 3
    if kind == "cylinder":
        return math.pi * primitive["radius"] ** 2 * primitive["height"]
    if kind == "ellipsoid":
        return 4.0 / 3.0 * math.pi * float(np.prod(primitive["radii"]))
    raise ValueError(f"unknown primitive type {kind!r}")


def _max_edge_length(mesh: trimesh.Trimesh) -> float:
    return float(mesh.edges_unique_length.max())


# Curved shapes get at least this much tessellation whatever max_edge is, so the volume (and the
# surface normals the analysis uses) stay within 1 % of the ideal shape: an icosphere of 3
# subdivisions is 0.86 % short of the sphere's volume, a 48-gon 0.29 % short of the circle's area.
_MIN_ICOSPHERE_SUBDIVISIONS = 3
_MIN_CYLINDER_SECTIONS = 48


def _steps(length: float, step: float) -> int:
    """Number of equal intervals of ``length`` so that each is ≤ ``step``."""
    return max(1, int(math.ceil(length / step - 1e-9)))


def _quads(rows: int, cols: int, offset: int = 0) -> np.ndarray:
    """Two triangles per cell of a (rows+1) x (cols+1) vertex grid stored row-major."""
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    a = (i * (cols + 1) + j).ravel() + offset
    b, c, d = a + 1, a + cols + 1, a + cols + 2
    return np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])


def _closed(vertices: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    """Weld the shared seams, orient outward, and insist on a closed surface."""
    mesh = trimesh.Trimesh(vertices, faces, process=True)  # process merges coincident seam vertices
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    # built with outward winding; checking is cheap, trimesh's BFS repair is not
    if not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
        raise RuntimeError("generated primitive mesh is not a closed outward surface")
    return mesh


def _box_mesh(size: np.ndarray, max_edge: float) -> trimesh.Trimesh:
    # A regular grid on each face (cell side ≤ max_edge/√2, so the diagonal is ≤ max_edge) gives
    # uniformly spaced vertices (the analysis's contact candidates) and ~half the faces that
    # bisecting a 12-triangle box produces. Seams share identical coordinates and are welded.
    step = max_edge / math.sqrt(2.0)
    n = [_steps(float(x), step) for x in size]
    half = size / 2.0
    axes = [np.linspace(-half[k], half[k], n[k] + 1) for k in range(3)]
    verts, faces, count = [], [], 0
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3  # (a, b, c) is cyclic, so b x c = +a
        for sign in (-1.0, 1.0):
            gb, gc = np.meshgrid(axes[b], axes[c], indexing="ij")
            v = np.empty((gb.size, 3))
            v[:, a], v[:, b], v[:, c] = sign * half[a], gb.ravel(), gc.ravel()
            f = _quads(n[b], n[c], count)
            verts.append(v)
            # _quads winds (col step) x (row step) = c x b = -a: flip on the + side
            faces.append(f[:, ::-1] if sign > 0 else f)
            count += len(v)
    return _closed(np.concatenate(verts), np.concatenate(faces))


def _cylinder_mesh(radius: float, height: float, max_edge: float) -> trimesh.Trimesh:
    # Side: n sections x m rings; caps: K concentric rings of the same n sections plus a centre.
    # Chord, ring spacing and radial spacing are all ≤ max_edge/√2, so every diagonal is too.
    step = max_edge / math.sqrt(2.0)
    ratio = min(1.0, step / (2.0 * radius))
    n = max(_MIN_CYLINDER_SECTIONS, int(math.ceil(math.pi / math.asin(ratio))))
    m = _steps(height, step)
    k = _steps(radius, step)
    theta = 2.0 * math.pi * np.arange(n) / n
    ring = np.stack([np.cos(theta), np.sin(theta)], 1)
    verts, faces = [], []

    def ring_grid(radii: np.ndarray, z: np.ndarray) -> int:
        # rows = radii/z pairs, cols = n angles + 1 duplicate seam column (welded later)
        start = sum(len(v) for v in verts)
        cols = np.concatenate([ring, ring[:1]])
        v = np.empty((len(radii), n + 1, 3))
        v[..., :2] = radii[:, None, None] * cols[None]
        v[..., 2] = z[:, None]
        verts.append(v.reshape(-1, 3))
        return start

    zs = np.linspace(-height / 2.0, height / 2.0, m + 1)
    start = ring_grid(np.full(m + 1, radius), zs)
    faces.append(_quads(m, n, start))  # rows go up in z, cols go counter-clockwise: outward
    radii = radius * np.arange(1, k + 1) / k
    for sign in (-1.0, 1.0):
        start = ring_grid(radii, np.full(k, sign * height / 2.0))
        annulus = _quads(k - 1, n, start)[:, ::-1]  # rows outward x cols CCW is -z: flip to +z
        centre = sum(len(v) for v in verts)
        verts.append(np.array([[0.0, 0.0, sign * height / 2.0]]))
        fan = np.stack([np.full(n, centre), start + np.arange(n), start + np.arange(n) + 1], 1)
        cap = np.concatenate([annulus, fan])
        # the cap now faces +z; flip it for the bottom cap
        faces.append(cap if sign > 0 else cap[:, ::-1])
    return _closed(np.concatenate(verts), np.concatenate(faces))


def _ellipsoid_mesh(radii: np.ndarray, max_edge: float) -> trimesh.Trimesh:
    # an icosphere is near-uniform; refine until the scaled result meets the edge bound
    for subdivisions in range(_MIN_ICOSPHERE_SUBDIVISIONS, 10):
        unit = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
        mesh = trimesh.Trimesh(unit.vertices * radii, unit.faces, process=True)
        if _max_edge_length(mesh) <= max_edge:
            return _closed(mesh.vertices, mesh.faces)
    raise ValueError(f"max_edge {max_edge} m is too small for an ellipsoid of radii {radii.tolist()}")


def primitive_mesh(primitive: dict, max_edge: float) -> trimesh.Trimesh:
    """Watertight triangle mesh of ``primitive`` (object frame, centred, cylinder axis z).

    Every edge is ≤ ``max_edge`` metres; normals point outward; vertices lie on the ideal surface.
    """
    if not max_edge > 0:
        raise ValueError(f"max_edge must be > 0, got {max_edge}")
    kind = primitive["type"]
    if kind == "box":
        return _box_mesh(np.asarray(primitive["size"], dtype=np.float64), max_edge)
    if kind == "sphere":
        return _ellipsoid_mesh(np.full(3, float(primitive["radius"])), max_edge)
    if kind == "ellipsoid":
        return _ellipsoid_mesh(np.asarray(primitive["radii"], dtype=np.float64), max_edge)
    if kind == "cylinder":
        return _cylinder_mesh(float(primitive["radius"]), float(primitive["height"]), max_edge)
    raise ValueError(f"unknown primitive type {kind!r}")


def cylinder_surface(vertices: np.ndarray) -> trimesh.Trimesh:
    """The fewest triangles over the same planes as a cylinder primitive's mesh (object frame,
    axis z, centred: `primitive_mesh`'s, ``vertices`` [V,3] as stored, any dtype): each side
    section as one quad from cap to cap, each cap as a fan of the rim around its centre.

    Every side section of the mesh is a planar strip (its rings share their angles) and each cap
    a plane, so the union of its faces is the same surface: a depth image of the two differs by
    float rounding alone, from a fortieth of the faces of a 3 mm mesh. The rims are the mesh's
    own vertices (as stored, so rounded alike); 4 n faces for n sections. Raises ValueError when
    ``vertices`` do not hold two matching rims (not a cylinder primitive's mesh).
    """
    v = np.asarray(vertices)
    radius = np.hypot(v[:, 0], v[:, 1])
    on_rim = radius >= radius.max() * (1.0 - 1e-5)  # the next ring in is a step (≥ 1/48) inside
    rims = []
    for z in (v[:, 2].min(), v[:, 2].max()):
        ring = v[on_rim & (v[:, 2] == z)]
        rims.append(ring[np.argsort(np.arctan2(ring[:, 1], ring[:, 0]), kind="stable")])
    bottom, top = rims
    if len(bottom) < 3 or len(bottom) != len(top) or not np.array_equal(bottom[:, :2], top[:, :2]):
        raise ValueError(f"not a cylinder primitive's mesh: rims of {len(bottom)} and {len(top)} vertices")
    n = len(top)
    centres = np.zeros((2, 3), v.dtype)
    centres[:, 2] = bottom[0, 2], top[0, 2]
    i = np.arange(n)
    j = (i + 1) % n
    faces = np.concatenate(
        [
            np.stack([i, j, n + j], 1),  # rims counter-clockwise seen from +z: outward
            np.stack([i, n + j, n + i], 1),
            np.stack([np.full(n, 2 * n + 1), n + i, n + j], 1),  # top cap, +z
            np.stack([np.full(n, 2 * n), j, i], 1),  # bottom cap, -z
        ]
    )
    return trimesh.Trimesh(np.concatenate([bottom, top, centres]), faces, process=False)
