"""Mesh import, repair, decomposition and object sets, on real files (trimesh, Open3D, pybullet)."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh

from datagen.errors import ItemError, ManifestError
from datagen.geometry.primitives import closed_form_volume, primitive_mesh
from datagen.objects.build import ObjectParams, build_object, object_record
from datagen.objects.decomposition import (
    convex_parts,
    decomposition_fidelity,
    pack_parts,
    unpack_parts,
    vhacd_parts,
)
from datagen.objects.mesh import load_mesh, prepare_mesh
from datagen.objects.sources import (
    HOUSEHOLD,
    ObjectSource,
    enumerate_set,
    package_path,
    pybullet_data_dir,
    source_file,
)
from datagen.pipeline.plan import own_digest
from datagen.pipeline.stage import WorkItem

BUILD = ObjectParams(
    max_edge=0.004,
    max_faces=50_000,
    density=150.0,
    friction=1.0,
    vhacd_resolution=50_000,
    vhacd_max_hulls=32,
    decomposition="vhacd",  # fast; CoACD has its own tests
)
BOX = (0.04, 0.05, 0.06)


def _prepare(path: Path, **kw) -> trimesh.Trimesh:
    args = dict(source=str(path), scale=1.0, max_edge=0.005, max_faces=50_000) | kw
    return prepare_mesh(load_mesh(path), **args)


def _write_stl(path: Path, triangles: np.ndarray) -> None:
    """Binary STL of triangles [N,3,3] (normals left zero; readers recompute them)."""
    record = np.zeros(len(triangles), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    record["v"] = triangles
    with open(path, "wb") as fh:
        fh.write(b"\0" * 80 + np.uint32(len(triangles)).tobytes() + record.tobytes())


def _uv_sphere(n_theta: int, n_phi: int, radius: float) -> np.ndarray:
    """Triangles [2 n_theta n_phi - 2 n_phi, 3, 3] of a closed latitude-longitude sphere."""
    theta = np.linspace(0.0, np.pi, n_theta + 1)
    phi = np.linspace(0.0, 2 * np.pi, n_phi + 1)[:-1]
    t, p = np.meshgrid(theta, phi, indexing="ij")
    v = radius * np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).astype(np.float32)
    i, j = np.meshgrid(np.arange(n_theta), np.arange(n_phi), indexing="ij")
    j1 = (j + 1) % n_phi
    a, b, c, d = v[i, j], v[i + 1, j], v[i + 1, j1], v[i, j1]
    # drop the triangles that collapse at the poles
    lower = np.stack([a, b, c], -2)[:-1].reshape(-1, 3, 3)
    upper = np.stack([a, c, d], -2)[1:].reshape(-1, 3, 3)
    return np.concatenate([lower, upper])


@pytest.fixture(scope="module")
def big_stl(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("big") / "sphere_2m.stl"
    _write_stl(path, _uv_sphere(1000, 1000, 0.05))  # 1 998 000 faces, ~100 MB
    return path


# ---------------------------------------------------------------------------------------------
# bad inputs: ItemError naming the file


def test_missing_and_empty_files(tmp_path):
    with pytest.raises(ItemError, match=r"nothere\.obj: file not found"):
        load_mesh(tmp_path / "nothere.obj")
    empty = tmp_path / "empty.obj"
    empty.write_bytes(b"")
    with pytest.raises(ItemError, match=r"empty\.obj: empty file"):
        load_mesh(empty)


def test_text_file_named_obj(tmp_path):
    path = tmp_path / "notes.obj"
    path.write_text("shopping list\n- milk\n- eggs\n")
    with pytest.raises(ItemError, match=r"notes\.obj: (no faces|cannot parse)"):
        load_mesh(path)


def test_a_point_cloud_is_named_so(tmp_path):
    path = tmp_path / "scan.ply"
    trimesh.PointCloud(np.random.default_rng(0).random((50, 3)) * 0.05).export(path)
    with pytest.raises(ItemError) as err:
        load_mesh(path)
    assert str(err.value) == f"{path}: a point cloud, no faces: a triangle mesh is needed"


def test_garbage_binary_stl(tmp_path):
    path = tmp_path / "garbage.stl"
    path.write_bytes(bytes(range(256)) * 3)
    with pytest.raises(ItemError, match=r"garbage\.stl"):
        load_mesh(path)


def test_nan_vertices(tmp_path):
    path = tmp_path / "nan.obj"
    path.write_text("v nan 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 4 2\nf 2 4 3\n")
    with pytest.raises(ItemError, match=r"nan\.obj: non-finite"):
        load_mesh(path)


def test_unsupported_suffix(tmp_path):
    path = tmp_path / "mesh.off"
    path.write_text("OFF\n")
    with pytest.raises(ItemError, match=r"mesh\.off: unsupported"):
        load_mesh(path)


def test_flat_mesh(tmp_path):
    # a closed box 50 µm thick: watertight, but no graspable volume
    path = tmp_path / "sheet.stl"
    trimesh.creation.box((0.05, 0.05, 5e-5)).export(path)
    with pytest.raises(ItemError, match=r"sheet\.stl: flat mesh"):
        _prepare(path)
    # a single-sided square: flat too (checked before it is found open)
    square = tmp_path / "square.obj"
    square.write_text("v 0 0 0\nv 0.1 0 0\nv 0.1 0.1 0\nv 0 0.1 0\nf 1 2 3\nf 1 3 4\n")
    with pytest.raises(ItemError, match=r"square\.obj: flat mesh"):
        _prepare(square)


def test_tiny_volume(tmp_path):
    path = tmp_path / "speck.stl"
    trimesh.creation.box((0.5e-3, 0.5e-3, 0.5e-3)).export(path)  # 1.25e-10 m³
    with pytest.raises(ItemError, match=r"speck\.stl: zero volume"):
        _prepare(path)


def test_open_mesh_that_cannot_be_repaired(tmp_path):
    box = primitive_mesh({"type": "box", "size": [0.04, 0.04, 0.04]}, 0.005)
    keep = box.triangles_center[:, 2] < 0.02 - 1e-9  # drop the whole top side: a 40-edge hole
    open_box = trimesh.Trimesh(box.vertices, box.faces[keep])
    # trimesh's own repair cannot close it (triangle and quad holes only)
    check = open_box.copy()
    trimesh.repair.fill_holes(check)
    assert not check.is_watertight
    path = tmp_path / "open_box.ply"
    open_box.export(path)
    with pytest.raises(ItemError, match=r"open_box\.ply: open mesh, \d+ boundary edges after repair") as err:
        _prepare(path)
    assert int(str(err.value).split("open mesh, ")[1].split()[0]) >= 32
    # the opening is the top's 4 x 40 mm; caps reach half the 69.3 mm diagonal
    assert (
        "its largest opening is 160 mm around, and an opening of more than four edges is capped up to 35 mm"
        in str(err.value)
    )


def test_a_surface_with_a_non_manifold_edge_is_named_so(tmp_path):
    # two cubes in one body sharing an edge: no boundary, but that edge has four faces
    a = trimesh.creation.box((0.02, 0.02, 0.02))
    b = a.copy()
    b.apply_translation([0.02, 0.02, 0.0])
    path = tmp_path / "edge.stl"
    trimesh.util.concatenate([a, b]).export(path)
    with pytest.raises(ItemError) as err:
        _prepare(path)
    assert str(err.value) == (
        f"{path}: not a closed surface: 1 non-manifold edge(s) (shared by more than two faces) after "
        "repair; separate the bodies that meet there in the file"
    )


def test_small_hole_is_capped(tmp_path):
    # one missing face of a finely meshed box: a 3-edge hole that repair must close
    box = primitive_mesh({"type": "box", "size": [0.04, 0.04, 0.04]}, 0.005)
    holed = trimesh.Trimesh(box.vertices, box.faces[1:])
    assert not holed.is_watertight
    path = tmp_path / "holed.obj"
    holed.export(path)
    mesh = _prepare(path)
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(0.04**3, rel=1e-6)
    repair = mesh.metadata["repair"]  # a flat hole: the fill cannot change the volume
    assert repair.holes == 1 and repair.volume == pytest.approx(0.0, abs=1e-15)


def test_a_repair_that_guesses_the_shape_fails_with_its_figures(tmp_path):
    # a 30 x 50 x 200 mm box missing two triangles that share its edge between the -x and -y
    # faces: the 4-edge hole can be filled either way round; the wrong diagonal cuts a corner of
    # 1/6 of the box off (the hull of the hole's boundary), which used to pass silently
    box = trimesh.creation.box((0.03, 0.05, 0.2))
    normals = box.face_normals
    first, second = next((i, j) for i, j in box.face_adjacency if abs(normals[i] @ normals[j]) < 0.5)
    keep = np.ones(len(box.faces), bool)
    keep[[first, second]] = False
    path = tmp_path / "cut_box.obj"
    trimesh.Trimesh(box.vertices, box.faces[keep]).export(path)
    source = ObjectSource(object_id="cut_box", set="f", source=str(path), scale=1.0)
    with pytest.raises(
        ItemError, match=r"cut_box\.obj: closing 1 hole\(s\) could change the volume by 16\.7%"
    ):
        build_object(source, work_dir=tmp_path, params=BUILD)
    # above the tolerance the item is built and the repair recorded with the object
    attrs = build_object(source, work_dir=tmp_path, params=replace(BUILD, max_repair_fraction=0.2))["attrs"]
    assert attrs["repair_holes"] == 1 and attrs["repair_volume_fraction"] == pytest.approx(1 / 6, rel=0.02)


def test_parts_touching_along_an_edge(tmp_path):
    # two cubes as two OBJ objects sharing an edge: welded, that edge has 4 faces (non-manifold);
    # each object is closed on its own, then they are united
    a = trimesh.creation.box((0.02, 0.02, 0.02))
    b = a.copy()
    b.apply_translation([0.02, 0.02, 0.0])
    lines, count = [], 0
    for k, part in enumerate((a, b)):
        lines.append(f"o part{k}")
        lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in part.vertices]
        lines += [f"f {i + 1 + count} {j + 1 + count} {m + 1 + count}" for i, j, m in part.faces]
        count += len(part.vertices)
    path = tmp_path / "two_cubes.obj"
    path.write_text("\n".join(lines) + "\n")
    welded = load_mesh(path)
    welded.merge_vertices()
    assert not welded.is_watertight
    mesh = _prepare(path)
    assert mesh.is_watertight
    # bodies are grown by BODY_WELD_GAP / 2 (5 µm) before the union: +0.1 % here
    assert mesh.volume == pytest.approx(2 * 0.02**3, rel=2e-3)


def test_too_many_faces_after_remeshing(tmp_path):
    path = tmp_path / "large_box.stl"
    trimesh.creation.box((0.2, 0.2, 0.2)).export(path)
    with pytest.raises(ItemError, match=r"large_box\.stl: mesh too big at max_edge"):
        _prepare(path, max_edge=0.001, max_remeshed_faces=100_000)


def test_huge_mesh_is_decimated(big_stl):
    # its speed is `datagen bench objects`'s to measure, not a test's
    mesh = load_mesh(big_stl)
    assert len(mesh.faces) == 1_998_000
    mesh = prepare_mesh(mesh, source=str(big_stl), scale=1.0, max_edge=0.01, max_faces=100_000)
    assert len(mesh.faces) <= 100_000
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(4 / 3 * np.pi * 0.05**3, rel=0.01)


def test_huge_mesh_refused_above_max_input_faces(big_stl, tmp_path):
    with pytest.raises(
        ItemError, match=r"sphere_2m\.stl: 1998000 faces is more than max_input_faces=1000000"
    ):
        load_mesh(big_stl, max_faces=1_000_000)
    # refused from the header alone: a binary STL whose 2 M triangles are all zero bytes (a sparse
    # file) would fail as degenerate if its body were parsed
    hollow = tmp_path / "hollow.stl"
    with open(hollow, "wb") as fh:
        fh.write(bytes(80) + np.uint32(2_000_000).tobytes())
        fh.truncate(84 + 50 * 2_000_000)
    with pytest.raises(ItemError, match=r"hollow\.stl: 2000000 faces is more than max_input_faces=1000000"):
        load_mesh(hollow, max_faces=1_000_000)
    # and by prepare_mesh for a mesh already in memory
    small = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
    with pytest.raises(ItemError, match=r"ball: 1280 faces is more than max_input_faces=1000"):
        prepare_mesh(small, source="ball", scale=1.0, max_edge=0.01, max_faces=500, max_input_faces=1000)


def test_folder_without_meshes(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "readme.txt").write_text("no meshes here")
    with pytest.raises(ManifestError, match="empty"):
        enumerate_set({"name": "mine", "builtin": "", "folder": "empty"}, tmp_path)
    with pytest.raises(ManifestError, match="absent"):
        enumerate_set({"name": "mine", "builtin": "", "folder": "absent"}, tmp_path)
    with pytest.raises(ValueError, match="primitives"):
        enumerate_set({"name": "mine", "builtin": "kitchen"}, tmp_path)


# ---------------------------------------------------------------------------------------------
# good inputs


@pytest.fixture
def box_folder(tmp_path) -> Path:
    folder = tmp_path / "boxes"
    folder.mkdir()
    box = trimesh.creation.box(BOX)
    box.apply_translation([0.01, 0.0, 0.02])  # off-centre: the mesh frame must be kept
    for suffix in ("stl", "ply", "obj", "glb"):
        box.export(folder / f"box.{suffix}")
    (folder / "sub").mkdir()
    box.export(folder / "sub" / "other box.obj")
    return folder


def test_folder_of_four_formats(box_folder, tmp_path):
    sources = enumerate_set({"name": "mine", "builtin": "", "folder": "boxes"}, tmp_path)
    # colliding stems get path-and-suffix ids; odd characters become "_"
    assert [s.object_id for s in sources] == ["box_glb", "box_obj", "box_ply", "box_stl", "other_box"]
    for src in sources:
        assert Path(src.source).is_absolute() and src.set == "mine" and src.scale == 1.0
        record = build_object(src, work_dir=tmp_path / "work", params=BUILD)
        attrs, data = record["attrs"], record["datasets"]
        assert attrs["volume"] == pytest.approx(np.prod(BOX), rel=1e-6)
        assert attrs["mass"] == pytest.approx(150.0 * np.prod(BOX), rel=1e-6)
        np.testing.assert_allclose(attrs["extents"], sorted(BOX), atol=1e-6)
        np.testing.assert_allclose(attrs["center_mass"], [0.01, 0.0, 0.02], atol=1e-6)
        assert attrs["source_sha256"] == hashlib.sha256(Path(src.source).read_bytes()).hexdigest()
        assert attrs["primitive"] == "" and attrs["family"] == ""
        edges = data["vertices"][data["faces"][:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)]
        assert np.linalg.norm(edges[:, 0] - edges[:, 1], axis=1).max() <= BUILD.max_edge + 1e-6
        # a box is convex: one part, its 8 corners
        assert data["convex_parts/offsets"].tolist() == [0, 8]


def test_object_record_layout(tmp_path):
    mesh = primitive_mesh({"type": "box", "size": [0.02, 0.03, 0.04]}, 0.01)
    parts = [np.zeros((4, 3)), np.ones((5, 3))]
    record = object_record(
        mesh,
        object_id="thing",
        set_name="s",
        source="/x/thing.obj",
        source_sha256="ab" * 32,
        scale=0.5,
        density=200.0,
        friction=0.8,
        primitive=None,
        parts=parts,
    )
    d, a = record["datasets"], record["attrs"]
    assert set(record) == {"datasets", "attrs"}
    assert d["vertices"].dtype == np.float32 and d["vertices"].shape[1] == 3
    assert d["faces"].dtype == np.int32 and d["faces"].shape[1] == 3
    assert d["vertex_normals"].dtype == np.float32 and d["vertex_normals"].shape == d["vertices"].shape
    assert d["convex_parts/vertices"].dtype == np.float32 and d["convex_parts/vertices"].shape == (9, 3)
    assert d["convex_parts/offsets"].dtype == np.int64 and d["convex_parts/offsets"].tolist() == [0, 4, 9]
    # outward normals: pointing away from the centre on this centred convex box
    assert np.all(np.einsum("ij,ij->i", d["vertex_normals"], d["vertices"]) > 0)
    assert a["mass"] == pytest.approx(200.0 * 0.02 * 0.03 * 0.04)
    for value in a.values():
        assert isinstance(value, (str, float, int)) or (
            isinstance(value, np.ndarray) and value.dtype == np.float64
        )


def test_primitive_object(tmp_path):
    src = next(
        s
        for s in enumerate_set({"name": "p", "builtin": "primitives"}, tmp_path)
        if s.object_id == "cylinder_000"
    )
    record = build_object(src, work_dir=tmp_path, params=BUILD)
    a, d = record["attrs"], record["datasets"]
    prim = json.loads(a["primitive"])
    assert prim == {"type": "cylinder", "radius": 0.015, "height": 0.04}
    assert a["family"] == "cylinder" and a["source"] == "generated:cylinder"
    assert a["volume"] == pytest.approx(closed_form_volume(prim), rel=1e-12)
    assert a["source_sha256"] == hashlib.sha256(src.primitive_json.encode()).hexdigest()
    assert d["convex_parts/vertices"].shape == (0, 3) and d["convex_parts/offsets"].tolist() == [0]
    np.testing.assert_allclose(a["extents"], [0.03, 0.03, 0.04])


def test_fit_middle_extent(box_folder, tmp_path):
    spec = {"name": "fit", "builtin": "", "folder": "boxes", "fit_middle_extent": 0.07, "scale": 3.0}
    src = enumerate_set(spec, tmp_path)[0]
    record = build_object(src, work_dir=tmp_path / "work", params=BUILD)
    assert record["attrs"]["extents"][1] == pytest.approx(0.07, rel=1e-6)
    assert record["attrs"]["scale"] == pytest.approx(0.07 / 0.05)
    # primitives too: a 0.02 x 0.05 x 0.08 box scaled to a 0.06 middle extent
    prim = enumerate_set(
        {"name": "p", "builtin": "primitives", "families": ["box"], "fit_middle_extent": 0.06}, tmp_path
    )
    a = build_object(prim[0], work_dir=tmp_path, params=BUILD)["attrs"]
    np.testing.assert_allclose(a["extents"], [0.024, 0.06, 0.096], atol=1e-9)
    assert json.loads(a["primitive"])["size"] == pytest.approx([0.024, 0.06, 0.096])


def test_max_middle_extent_shrinks_only_the_larger_objects(box_folder, tmp_path):
    # boxes (0.02, 0.05, 0.08) x 1, 1.5, 2: middle extents 0.05, 0.075, 0.1; capped at 0.07
    spec = {"name": "p", "builtin": "primitives", "families": ["box"], "max_middle_extent": 0.07}
    boxes = enumerate_set(spec, tmp_path)[:3]
    extents = [build_object(b, work_dir=tmp_path, params=BUILD)["attrs"]["extents"] for b in boxes]
    np.testing.assert_allclose(extents[0], [0.02, 0.05, 0.08], atol=1e-9)  # smaller: kept
    np.testing.assert_allclose(extents[1], [0.028, 0.07, 0.112], atol=1e-9)
    np.testing.assert_allclose(extents[2], [0.028, 0.07, 0.112], atol=1e-9)
    # after the set's scale: the 0.04 x 0.05 x 0.06 box at scale 3 (middle 0.15) ends at 0.07
    folder = {"name": "m", "folder": "boxes", "scale": 3.0, "max_middle_extent": 0.07}
    mesh = enumerate_set(folder, tmp_path)[0]
    record = build_object(mesh, work_dir=tmp_path / "work", params=BUILD)
    assert record["attrs"]["scale"] == pytest.approx(0.07 / 0.05)
    # at its default (off) the new field stays out of the input digest: the digest before it
    plain = enumerate_set({"name": "p", "builtin": "primitives", "families": ["box"]}, tmp_path)[2]
    digest = own_digest("objects", WorkItem(key="p.box_002", payload=plain))
    assert digest == "78eb185a3df53099fc78ddc870b9ecb89b24f9cdb11d98c174241be0493748d5"
    capped = own_digest("objects", WorkItem(key="p.box_002", payload=boxes[2]))
    assert capped != digest
    with pytest.raises(ValueError, match="max_middle_extent must be >= 0"):
        enumerate_set({**spec, "max_middle_extent": -1.0}, tmp_path)


def test_duck_convex_parts(tmp_path):
    duck = pybullet_data_dir() / "duck.obj"
    mesh = prepare_mesh(load_mesh(duck), source=str(duck), scale=0.05, max_edge=0.003, max_faces=50_000)
    parts = vhacd_parts(mesh, resolution=100_000, max_hulls=32, work_dir=tmp_path)
    assert 2 <= len(parts) <= 32
    lo, hi = mesh.bounds
    for part in parts:
        assert part.dtype == np.float32 and part.ndim == 2 and part.shape[1] == 3 and len(part) >= 4
        # V-HACD's voxels overshoot by ~1 mm; parts are clipped to the duck's hull
        assert np.all(part >= lo - 1e-5) and np.all(part <= hi + 1e-5)
    hull_volume = sum(trimesh.convex.convex_hull(p).volume for p in parts)
    assert hull_volume == pytest.approx(mesh.volume, rel=0.25)
    assert (tmp_path / "vhacd_log.txt").stat().st_size > 0
    # the hull-count cap holds
    assert len(vhacd_parts(mesh, resolution=100_000, max_hulls=2, work_dir=tmp_path)) <= 2


def test_hull_count_cap_on_a_u_shape(tmp_path):
    # a U of three bars: concave, V-HACD splits it; at most max_hulls parts come back
    bars = [trimesh.creation.box((0.08, 0.02, 0.02))]
    for x in (-0.03, 0.03):
        bar = trimesh.creation.box((0.02, 0.02, 0.06))
        bar.apply_translation([x, 0.0, 0.04])
        bars.append(bar)
    u = trimesh.boolean.union(bars, engine="manifold")
    mesh = prepare_mesh(u, source="u", scale=1.0, max_edge=0.005, max_faces=50_000)
    assert len(vhacd_parts(mesh, resolution=50_000, max_hulls=32, work_dir=tmp_path)) >= 2
    capped = vhacd_parts(mesh, resolution=50_000, max_hulls=2, work_dir=tmp_path)
    assert len(capped) <= 2
    lo, hi = mesh.bounds
    assert all(np.all(p >= lo - 1e-5) and np.all(p <= hi + 1e-5) for p in capped)


def test_convex_input_gives_one_part(tmp_path):
    ball = primitive_mesh({"type": "sphere", "radius": 0.02}, 0.005)
    parts = convex_parts(ball, work_dir=tmp_path)
    assert len(parts) == 1
    assert len(parts[0]) == len(ball.vertices)
    assert not (tmp_path / "vhacd_input.obj").exists()  # V-HACD skipped


def test_pack_unpack_round_trip():
    rng = np.random.default_rng(0)
    parts = [rng.random((n, 3)).astype(np.float32) for n in (4, 9, 5)]
    vertices, offsets = pack_parts(parts)
    assert vertices.shape == (18, 3) and vertices.dtype == np.float32
    assert offsets.tolist() == [0, 4, 13, 18] and offsets.dtype == np.int64
    for a, b in zip(parts, unpack_parts(vertices, offsets), strict=True):
        np.testing.assert_array_equal(a, b)
    vertices, offsets = pack_parts([])
    assert vertices.shape == (0, 3) and offsets.tolist() == [0]
    assert unpack_parts(vertices, offsets) == []
    with pytest.raises(ValueError):
        unpack_parts(np.zeros((3, 3)), np.array([0, 2]))


def test_household_set_builds(tmp_path):
    sources = enumerate_set({"name": "home", "builtin": "household"}, tmp_path)
    ids = [s.object_id for s in sources]
    assert ids == sorted(h[0] for h in HOUSEHOLD)
    assert {"duck", "mug", "teddy", "jenga", "bunny"} <= set(ids)
    for src in sources:
        record = build_object(src, work_dir=tmp_path, params=BUILD)
        a, d = record["attrs"], record["datasets"]
        mesh = trimesh.Trimesh(d["vertices"], d["faces"], process=False)
        assert mesh.is_watertight, src.object_id
        # graspable sizes: 10 to 250 mm
        assert a["extents"][0] >= 0.01 and a["extents"][2] <= 0.25, (src.object_id, a["extents"])
        assert len(d["convex_parts/offsets"]) >= 2
    jenga = next(s for s in sources if s.object_id == "jenga")
    assert jenga.axis_scale == (0.15, 0.05, 0.03)


def test_procedural_set():
    sources = enumerate_set({"name": "proc", "builtin": "procedural"}, Path("."))
    assert len(sources) == 1000
    assert sources[0].object_id == "random_000" and sources[-1].object_id == "random_999"
    assert sources[0].scale == pytest.approx(0.015)  # from 000.urdf
    assert sources[0].source == "pybullet_data/random_urdfs/000/000.obj"
    assert all(source_file(s.source).is_file() for s in sources[:3])
    limited = enumerate_set({"name": "proc", "builtin": "procedural", "limit": 5, "scale": 2.0}, Path("."))
    assert [s.object_id for s in limited] == [
        "random_000",
        "random_250",
        "random_500",
        "random_749",
        "random_999",
    ]
    assert limited[0].scale == pytest.approx(0.03)


def test_built_in_files_are_named_inside_their_package_and_found_in_any_install(tmp_path):
    # the name is the same in every install, so the same manifest gives the same items anywhere
    household = enumerate_set({"name": "h", "builtin": "household"}, tmp_path)
    [duck] = [s for s in household if s.object_id == "duck"]
    here = pybullet_data_dir().resolve() / "duck.obj"
    assert duck.source == "pybullet_data/duck.obj" and source_file(duck.source) == here
    # an absolute path of another install's pybullet_data (as earlier releases named them), gone
    # from this machine: this install's file; while it exists, that file
    elsewhere = tmp_path / "venv" / "site-packages" / "pybullet_data" / "duck.obj"
    assert package_path(str(elsewhere)) == "duck.obj" and source_file(str(elsewhere)) == here
    elsewhere.parent.mkdir(parents=True)
    elsewhere.write_bytes(here.read_bytes())
    assert source_file(str(elsewhere)) == elsewhere
    # a file of the user's own stays where it is, present or not
    mine = tmp_path / "meshes" / "duck.obj"
    assert package_path(str(mine)) is None and source_file(str(mine)) == mine


def test_object_sources_are_hashable_and_deterministic(tmp_path):
    a = enumerate_set({"name": "p", "builtin": "primitives", "limit": 10}, tmp_path)
    b = enumerate_set({"name": "p", "builtin": "primitives", "limit": 10}, tmp_path)
    assert a == b and len(set(a)) == 10
    assert isinstance(a[0], ObjectSource) and a[0].primitive == {"type": "box", "size": [0.02, 0.02, 0.02]}
    ids = [s.object_id for s in a]
    assert ids[0] == "cube_000" and ids[-1] == "cylinder_079"


def test_coacd_parts_hug_a_torus(tmp_path):
    # a concave object built through the objects stage with its default decomposition: the parts'
    # phantom volume, p90 surface deviation and coverage meet the targets, and are stored
    path = tmp_path / "torus.stl"
    trimesh.creation.torus(major_radius=0.03, minor_radius=0.01, major_sections=32, minor_sections=16).export(
        path
    )
    source = ObjectSource(object_id="torus", set="f", source=str(path), scale=1.0)
    record = build_object(source, work_dir=tmp_path, params=replace(BUILD, decomposition="coacd"))
    attrs, data = record["attrs"], record["datasets"]
    assert (
        attrs["decomposition"] == "coacd" and attrs["num_parts"] == len(data["convex_parts/offsets"]) - 1 >= 4
    )
    assert attrs["fidelity_phantom"] <= 0.05
    assert attrs["fidelity_deviation"][1] <= 5e-4
    assert attrs["fidelity_coverage"] >= 0.95
    # the measure itself: one part, the torus' hull, fills the hole: phantom = hull / torus - 1
    mesh = trimesh.Trimesh(data["vertices"], data["faces"])
    hull = decomposition_fidelity(mesh, [mesh.convex_hull.vertices])
    assert hull.phantom == pytest.approx(mesh.convex_hull.volume / mesh.volume - 1, rel=1e-4)
    assert hull.coverage == pytest.approx(1.0, abs=1e-6)
    # farthest: the centre of the hull's cap over the hole, √(R² + r²) - r from the tube
    assert hull.deviation[2] == pytest.approx(math.hypot(0.03, 0.01) - 0.01, rel=0.02)


def test_prepare_object_makes_the_objects_stage_item_of_an_in_memory_mesh(tmp_path):
    """A mesh in memory, prepared with the schema's defaults, is the item the objects stage makes
    of the same mesh written to a folder (defaults everywhere: 3 mm edges, CoACD, 150 kg/m³)."""
    from datagen.objects.build import prepare_object
    from datagen.pipeline.manifest import load_manifest
    from datagen.pipeline.record import Record
    from datagen.pipeline.runner import run
    from datagen.pipeline.shards import ShardReader, file_sha256, write_shard

    mesh = trimesh.creation.annulus(r_min=0.012, r_max=0.02, height=0.03, sections=24)  # concave: CoACD runs
    (tmp_path / "meshes").mkdir()
    path = tmp_path / "meshes" / "ring.stl"
    mesh.export(path)
    (tmp_path / "m.toml").write_text(
        '[dataset]\nname = "one"\nstages = ["objects"]\n[[objects.sets]]\nname = "f"\nfolder = "meshes"\n'
    )
    out = tmp_path / "d"
    run(load_manifest(tmp_path / "m.toml"), out, progress=False)
    entry = Record.load(out).stage_shards("objects")[0]
    with ShardReader(out / entry["path"], "datagen.objects", 1) as shard:
        staged = shard["f.ring"]
    loaded = trimesh.load(path)  # what the stage read, as a trimesh
    item = prepare_object(
        loaded, object_id="ring", set_name="f", source=str(path), source_sha256=file_sha256(path)
    )
    mine = tmp_path / "mine.h5"  # through the shard writer, as the stage stores it
    write_shard(
        mine,
        group="objects",
        items={"f.ring": item},
        attrs={"schema": "datagen.objects", "schema_version": 1},
    )
    with ShardReader(mine, "datagen.objects", 1) as shard:
        np.testing.assert_equal(shard["f.ring"], staged)
    # without a file, the source is hashed from the arrays; unknown parameters are refused
    assert prepare_object(loaded)["attrs"]["source_sha256"] != item["attrs"]["source_sha256"]
    with pytest.raises(TypeError, match="max_edges"):
        prepare_object(loaded, params=ObjectParams(max_edges=0.01))
    # prepare_mesh alone takes the same defaults
    assert np.max(prepare_mesh(loaded).edges_unique_length) <= ObjectParams().max_edge


def test_a_remeshed_object_stores_its_surface_and_inertia(tmp_path):
    """The objects item of a mesh whose edges were bisected keeps the surface before (what scenes
    render): the same surface in fewer faces, so it renders the same depth. Its stored inertia is
    what physics would integrate from the stored mesh, to the bit."""
    from datagen.objects.build import prepare_object
    from datagen.physics.bodies import ObjectSpec, mass_properties
    from datagen.scenes.cameras import intrinsics, look_at, render_depth

    mesh = trimesh.creation.annulus(r_min=0.012, r_max=0.02, height=0.03, sections=24)
    item = prepare_object(mesh, object_id="ring", work_dir=tmp_path)
    d, a = item["datasets"], item["attrs"]
    analysis = trimesh.Trimesh(d["vertices"], d["faces"], process=False)
    surface = trimesh.Trimesh(d["surface/vertices"], d["surface/faces"], process=False)
    assert len(surface.faces) * 10 < len(analysis.faces) and surface.is_watertight
    assert surface.volume == pytest.approx(analysis.volume, rel=1e-6)
    K = intrinsics(320, 240, 42.0)
    views = np.stack(
        [look_at(eye, (0.0, 0.0, 0.0)) for eye in ([0.0, 0.0, 0.2], [0.15, 0.05, 0.1], [0, -0.2, 0.01])]
    )
    exact, fewer = render_depth(analysis, views, K, 320, 240), render_depth(surface, views, K, 320, 240)
    hit = (exact > 0) & (fewer > 0)
    assert hit.sum() > 5000 and ((exact > 0) != (fewer > 0)).sum() <= 3  # silhouettes agree
    assert np.abs(exact - fewer)[hit].max() < 1e-6
    # physics reads the stored inertia instead of integrating the mesh: the same numbers
    stored = ObjectSpec.from_item(item)
    integrated = ObjectSpec.from_item(
        {"datasets": d, "attrs": {k: v for k, v in a.items() if k != "inertia"}}
    )
    assert stored.inertia is not None and integrated.inertia is None
    for given, computed in zip(mass_properties(stored), mass_properties(integrated), strict=True):
        np.testing.assert_array_equal(given, computed)
    # a primitive is rendered and simulated exactly as it is: neither is stored
    prim = build_object(
        next(
            s
            for s in enumerate_set({"name": "p", "builtin": "primitives"}, tmp_path)
            if s.object_id == "cube_000"
        ),
        work_dir=tmp_path,
        params=BUILD,
    )
    assert "surface/faces" not in prim["datasets"] and "inertia" not in prim["attrs"]
