"""The generated primitive set: counts, exact dimensions, and the meshes built from them."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from datagen.geometry.primitives import (
    FAMILIES,
    closed_form_volume,
    cylinder_surface,
    primitive_extents,
    primitive_mesh,
    primitive_table,
    scale_primitive,
)

TABLE = primitive_table()


def _family(name: str) -> list[dict]:
    return [e["primitive"] for e in TABLE if e["family"] == name]


def _mm(values) -> list[float]:
    return [round(v * 1000, 3) for v in values]


def test_counts_per_family_and_total():
    expected = {
        "cube": 6,
        "box": 5,
        "strip": 40,
        "thin_strip": 10,
        "sphere": 30,
        "ellipsoid": 25,
        "thin_cylinder": 10,
        "cylinder": 80,
    }
    assert expected == FAMILIES
    assert len(TABLE) == 206
    for family, n in expected.items():
        assert len(_family(family)) == n


def test_object_ids_are_family_and_index_and_unique():
    ids = [e["object_id"] for e in TABLE]
    assert len(set(ids)) == len(ids)
    assert ids[0] == "cube_000" and ids[-1] == "cylinder_079"
    for e in TABLE:
        assert re.fullmatch(rf"{e['family']}_\d{{3}}", e["object_id"])


def test_cubes_and_boxes():
    cubes = _family("cube")
    assert all(c["type"] == "box" for c in cubes)
    assert [c["size"] for c in cubes] == [[e, e, e] for e in (0.02, 0.03, 0.04, 0.05, 0.06, 0.07)]
    boxes = [b["size"] for b in _family("box")]
    assert boxes == [
        [0.02, 0.05, 0.08],
        [0.03, 0.075, 0.12],
        [0.04, 0.1, 0.16],
        [0.05, 0.125, 0.2],
        [0.06, 0.15, 0.24],
    ]


def test_strips_are_square_bars():
    strips = [s["size"] for s in _family("strip")]
    assert _mm(s[0] for s in strips) == [float(w) for w in range(21, 61)]
    for x, y, z in strips:
        assert x == y and z == round(4 * x, 6)
    assert strips[0] == [0.021, 0.021, 0.084] and strips[-1] == [0.06, 0.06, 0.24]
    thin = [s["size"] for s in _family("thin_strip")]
    assert _mm(s[0] for s in thin) == [float(w) for w in range(10, 20)]
    assert _mm(s[2] for s in thin) == [float(x) for x in range(80, 180, 10)]
    assert all(x == y for x, y, _ in thin)


def test_spheres_and_ellipsoids():
    spheres = _family("sphere")
    assert _mm(2 * s["radius"] for s in spheres) == [float(d) for d in range(30, 60)]
    ellipsoids = [e["radii"] for e in _family("ellipsoid")]
    expected = []
    for d in (0.030, 0.035, 0.040, 0.045, 0.050):
        for r in (1.2, 1.4, 1.6, 1.8, 2.0):
            expected.append(_mm([d / 2, d * (1 + r) / 4, d * r / 2]))
    assert [_mm(e) for e in ellipsoids] == expected


def test_cylinders():
    thin = _family("thin_cylinder")
    assert _mm(2 * c["radius"] for c in thin) == [float(d) for d in range(10, 20)]
    assert _mm(c["height"] for c in thin) == [float(h) for h in range(60, 160, 10)]
    grid = [(round(2 * c["radius"], 6), c["height"]) for c in _family("cylinder")]
    expected = [(d, round(h / 1000, 6)) for d in (0.03, 0.04, 0.05, 0.06) for h in range(40, 240, 10)]
    assert grid == expected


def test_families_subset_and_unknown():
    table = primitive_table(["sphere", "cube"])
    # canonical order whatever the order asked
    assert [e["family"] for e in table] == ["cube"] * 6 + ["sphere"] * 30
    with pytest.raises(ValueError, match="kitchen"):
        primitive_table(["kitchen"])


def test_scale_primitive_and_extents():
    box = {"type": "box", "size": [0.02, 0.05, 0.08]}
    assert scale_primitive(box, 0.5)["size"] == [0.01, 0.025, 0.04]
    cyl = scale_primitive({"type": "cylinder", "radius": 0.015, "height": 0.06}, 2.0)
    assert cyl == {"type": "cylinder", "radius": 0.03, "height": 0.12}
    assert primitive_extents(cyl).tolist() == [0.06, 0.06, 0.12]


def _check_mesh(prim: dict, max_edge: float) -> None:
    mesh = primitive_mesh(prim, max_edge)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.edges_unique_length.max() <= max_edge + 1e-12
    assert mesh.volume == pytest.approx(closed_form_volume(prim), rel=0.01)
    # centred at the origin (a regular n-gon's centroid is its centre whatever n)
    assert np.abs(mesh.center_mass).max() < 1e-9
    if prim["type"] == "box":
        np.testing.assert_allclose(mesh.extents, prim["size"], atol=1e-6)
    else:
        # vertices lie on the ideal surface
        extents = primitive_extents(prim)
        assert np.all(mesh.extents <= extents + 1e-9)
        assert np.all(mesh.extents >= extents * (1 - 2e-3))


def test_every_primitive_mesh_at_1cm():
    for e in TABLE:
        _check_mesh(e["primitive"], 0.01)


@pytest.mark.parametrize("object_id", ["cube_000", "box_004", "thin_strip_009", "sphere_029", "ellipsoid_024",
                                       "thin_cylinder_000", "cylinder_079"])  # fmt: skip
def test_primitive_mesh_at_3mm(object_id):
    prim = next(e["primitive"] for e in TABLE if e["object_id"] == object_id)
    _check_mesh(prim, 0.003)


def test_cylinder_axis_is_z():
    mesh = primitive_mesh({"type": "cylinder", "radius": 0.01, "height": 0.1}, 0.005)
    np.testing.assert_allclose(mesh.extents, [0.02, 0.02, 0.1], atol=1e-9)
    radial = np.linalg.norm(mesh.vertices[:, :2], axis=1)
    side = np.abs(np.abs(mesh.vertices[:, 2]) - 0.05) > 1e-9
    np.testing.assert_allclose(radial[side], 0.01, atol=1e-12)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_cylinder_surface_is_the_meshs_rims_in_4n_faces(dtype):
    prim = {"type": "cylinder", "radius": 0.03, "height": 0.1}
    mesh = primitive_mesh(prim, 0.003)
    coarse = cylinder_surface(mesh.vertices.astype(dtype))
    n = len(coarse.vertices) - 2  # two rims of n and the two cap centres
    assert n % 2 == 0 and len(coarse.faces) == 2 * n and n // 2 >= 48
    assert coarse.is_watertight and coarse.is_winding_consistent
    # the same polygon prism as the 3 mm mesh: its volume to float rounding, and the n-gon's in closed form
    sections = n // 2
    ngon = 0.5 * sections * math.sin(2 * math.pi / sections) * 0.03**2 * 0.1
    assert coarse.volume == pytest.approx(mesh.volume, rel=1e-6) == pytest.approx(ngon, rel=1e-6)
    # every vertex is one of the mesh's own, as stored; the caps' centres too
    stored = {tuple(v) for v in mesh.vertices.astype(dtype).tolist()}
    assert all(tuple(v) in stored for v in coarse.vertices.tolist())
    # outward: every face normal points away from the axis or along ±z at the caps
    normals, centres = coarse.face_normals, coarse.triangles_center
    side = np.abs(normals[:, 2]) < 1e-9
    assert (np.einsum("ij,ij->i", normals[side, :2], centres[side, :2]) > 0).all()
    assert (np.sign(normals[~side, 2]) == np.sign(centres[~side, 2])).all()
    with pytest.raises(ValueError, match="not a cylinder"):
        cylinder_surface(primitive_mesh({"type": "sphere", "radius": 0.02}, 0.003).vertices)


def test_bad_primitive():
    with pytest.raises(ValueError, match="torus"):
        primitive_mesh({"type": "torus"}, 0.01)
    with pytest.raises(ValueError, match="max_edge"):
        primitive_mesh({"type": "sphere", "radius": 0.01}, 0.0)
    assert math.isclose(closed_form_volume({"type": "ellipsoid", "radii": [1, 2, 3]}), 8 * math.pi)
