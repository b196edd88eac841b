"""The scenes stage on a tiny pipeline: layout, label invariants, worker-count independence."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from conftest import contents

from datagen.geometry.tray import inside_tray
from datagen.grasps.approach import approach_frames
from datagen.grasps.collision import collides_fcl
from datagen.grasps.gripper_file import load_gripper
from datagen.pipeline.items import iter_items
from datagen.pipeline.manifest import load_manifest
from datagen.pipeline.record import Record
from datagen.pipeline.runner import run
from datagen.pipeline.verify import verify_dataset
from datagen.scenes.labels import VALID, fixtures_mesh, scene_mesh
from datagen.tools.stats import dataset_stats

TINY = """
[dataset]
name = "tiny-scenes"
seed = 3

[objects]
shard_size = 4
max_edge = 0.006

[[objects.sets]]
name = "p"
builtin = "primitives"
families = ["cube", "box", "sphere", "cylinder"]
limit = 6

[analyze]
num_approaches = 16

[validate]
max_positives = 4
negative_fraction = 0.02

[scenes]
shard_size = 1
num_scenes = 2
objects_per_scene = [3, 5]
num_views = 6
width = 160
height = 120
snapshot_frames = [2, 5]
"""


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    base = tmp_path_factory.mktemp("scenes")
    (base / "m.toml").write_text(TINY)
    manifest = load_manifest(base / "m.toml")
    run(manifest, base / "j1", jobs=1, progress=False)
    return base, manifest


def test_scenes_verify_and_hold_their_invariants(tiny):
    base, manifest = tiny
    out = base / "j1"
    assert Record.load(out).failed == []
    assert verify_dataset(out)[1] == []
    scenes = dict(iter_items(Record.load(out), "scenes"))
    assert sorted(scenes) == ["scene_000000", "scene_000001"]
    for item in scenes.values():
        ds = item["datasets"]
        kept = len(ds["object_ids"])
        assert kept + len(json.loads(item["attrs"]["removed_objects"])) in (3, 5)
        assert inside_tray(ds["object_poses"][:, :3, 3]).all()
        assert ds["depth"].shape == (6, 120, 160) and ds["tsdf"].shape == (2, 128, 128, 96)
        np.testing.assert_array_equal(ds["snapshot_frames"], [2, 5])
        # Fusing more frames never loses an observation.
        assert (ds["weight"][1] >= ds["weight"][0]).all() and ds["weight"][1].max() <= 5
        n = len(ds["label"])
        assert ds["scene_free"].shape == (n, 16) and ds["visible"].shape == (n, 2)
        # A positive is physics-valid and has an approach free in the scene.
        assert (ds["physics"][ds["label"]] == VALID).all()
        assert ds["scene_free"][ds["label"]].any(axis=1).all()
        assert np.all(np.linalg.norm(ds["p2"] - ds["p1"], axis=1) <= 0.0801)
    assert "scenes: 2 scenes" in dataset_stats(out)


def test_same_scenes_whatever_the_worker_count(tiny):
    base, manifest = tiny
    run(manifest, base / "j2", jobs=2, progress=False)
    assert contents(base / "j1") == contents(base / "j2")


def test_stored_scene_mask_agrees_with_python_fcl_on_the_rebuilt_scene(tiny):
    base, _ = tiny
    record = Record.load(base / "j1")
    objects = dict(iter_items(record, "objects"))
    gripper = load_gripper("panda")
    checked = 0
    for _, item in iter_items(record, "scenes"):
        ds = item["datasets"]
        meshes = [
            trimesh.Trimesh(
                objects[k.decode()]["datasets"]["vertices"], objects[k.decode()]["datasets"]["faces"]
            )
            for k in ds["object_ids"]
        ]
        world = scene_mesh(meshes, ds["object_poses"], [fixtures_mesh()])
        pair = np.arange(len(ds["p1"]))
        p1, p2, a0 = (ds[name][pair].astype(np.float64) for name in ("p1", "p2", "approach0"))
        n, a = ds["scene_free"].shape
        frames = approach_frames(p1, p2, a0, a).reshape(-1, 4, 4)
        widths = np.repeat(np.linalg.norm(p2 - p1, axis=1), a)
        hit = collides_fcl(gripper, world.vertices, world.faces, frames, widths).reshape(n, a)
        assert not (ds["scene_free"] & hit).any()  # nothing stored free collides in the rebuilt scene
        assert (ds["scene_free"] | hit).mean() > 0.98  # and little is stored colliding that fcl finds free
        checked += n * a
    assert checked > 500


def test_show_and_export_write_previews_of_the_dataset(tiny, tmp_path):
    from datagen.tools.show import export_scene, show

    base, _ = tiny
    written = show(base / "j1", tmp_path / "png", objects=2, scenes=1)
    assert [p.name for p in written][-1] == "scene_000000.png" and len(written) == 3
    assert all(p.stat().st_size > 10_000 for p in written)
    (glb,) = export_scene(base / "j1", "scene_000000", glb=tmp_path / "s.glb")
    scene = trimesh.load(glb)
    item = dict(iter_items(Record.load(base / "j1"), "scenes"))["scene_000000"]["datasets"]
    assert len(scene.geometry) == len(item["object_ids"]) + 1 + len(item["p1"])


def test_speedups_read_as_before_where_a_resolved_table_lacks_the_key(tmp_path):
    # a manifest resolved today builds its scenes with the speedups; a [scenes] table resolved
    # before the key existed (an older record's, a dataset's or an evaluation's) reads as 0, the
    # way those scenes were built, and 0 hashes as the key's absence
    from datagen.evaluation.cells import scene_params
    from datagen.pipeline.manifest import manifest_hash
    from datagen.scenes.construct import SceneParams

    (tmp_path / "m.toml").write_text(TINY)
    manifest = load_manifest(tmp_path / "m.toml")
    assert SceneParams.from_table(manifest["scenes"]).speedups == 2 == manifest["scenes"]["speedups"]
    old = {key: value for key, value in manifest["scenes"].items() if key != "speedups"}
    assert SceneParams.from_table(old).speedups == 0
    assert scene_params({**old, "snapshot": 0}).speedups == 0
    hashes = {
        speedups: manifest_hash({**manifest, "scenes": {**old, "speedups": speedups}})
        for speedups in (0, 1, 2)
    }
    assert hashes[0] == manifest_hash({**manifest, "scenes": old}) != hashes[2] == manifest_hash(manifest)
    assert hashes[1] not in (hashes[0], hashes[2])  # a dataset built at 1 is its own
