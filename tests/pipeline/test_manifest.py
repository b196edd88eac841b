"""Manifest validation: defaults filled, bad keys and types rejected with the file and key named."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

from datagen.errors import ManifestError
from datagen.pipeline.manifest import load_manifest, manifest_hash
from datagen.pipeline.record import Record

REPO = Path(__file__).resolve().parents[2]

GOOD = """
[dataset]
name = "t"
seed = 5

[objects]
shard_size = 4

[[objects.sets]]
name = "prims"
builtin = "primitives"
families = ["cube"]
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "m.toml"
    path.write_text(text)
    return path


def test_defaults_are_filled(tmp_path):
    m = load_manifest(_write(tmp_path, GOOD))
    assert m["dataset"] == {
        "name": "t",
        "version": "1",
        "seed": 5,
        "stages": ["objects", "analyze", "validate", "scenes", "mine"],
    }
    assert m["objects"]["max_edge"] == 0.003 and m["objects"]["density"] == 150.0
    assert m["objects"]["sets"][0]["limit"] == 0 and m["objects"]["sets"][0]["scale"] == 1.0
    assert m["analyze"]["num_approaches"] == 64


def test_int_where_float_expected_is_accepted_as_float(tmp_path):
    m = load_manifest(_write(tmp_path, GOOD.replace("shard_size = 4", "shard_size = 4\ndensity = 200")))
    assert m["objects"]["density"] == 200.0 and isinstance(m["objects"]["density"], float)


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (("seed = 5", "seed = 5\ncolour = 3"), "unknown key 'dataset.colour'"),
        (('families = ["cube"]', 'families = ["cube"]\nlimt = 2'), r"unknown key 'objects.sets\[0\].limt'"),
        (("seed = 5", 'seed = "five"'), "'dataset.seed' must be int, got str"),
        (("shard_size = 4", "shard_size = true"), "'objects.shard_size' must be int, got bool"),
        (
            ('builtin = "primitives"', 'builtin = "kitchen"'),
            "'objects.sets\\[0\\].builtin' = 'kitchen' is not one of",
        ),
        (("shard_size = 4", "shard_size = 0"), "'objects.shard_size' = 0 is below its minimum 1"),
        (('name = "t"\n', ""), "missing required key 'dataset.name'"),
    ],
)
def test_bad_manifests_name_file_and_key(tmp_path, edit, expected):
    path = _write(tmp_path, GOOD.replace(*edit))
    with pytest.raises(ManifestError, match=expected) as err:
        load_manifest(path)
    assert str(path) in str(err.value)


def test_not_toml_and_missing_file(tmp_path):
    with pytest.raises(ManifestError, match="not valid TOML"):
        load_manifest(_write(tmp_path, "[dataset\nname="))
    with pytest.raises(ManifestError, match=r"nope\.toml: no such file \(a dataset manifest was expected\)"):
        load_manifest(tmp_path / "nope.toml")


def test_folder_is_resolved_against_the_manifest(tmp_path):
    text = GOOD.replace('builtin = "primitives"\nfamilies = ["cube"]', 'folder = "meshes"')
    m = load_manifest(_write(tmp_path, text))
    assert m["objects"]["sets"][0]["folder"] == str((tmp_path / "meshes").resolve())


def test_hash_is_canonical_and_sensitive(tmp_path):
    a = load_manifest(_write(tmp_path, GOOD))
    b = load_manifest(_write(tmp_path, GOOD.replace("seed = 5", 'seed = 5\nversion = "1"')))
    c = load_manifest(_write(tmp_path, GOOD.replace("seed = 5", "seed = 6")))
    assert manifest_hash(a) == manifest_hash(b) != manifest_hash(c)


def test_keys_added_later_leave_old_manifests_hash_unchanged(tmp_path):
    """A record resolved before the object sets gained `kind` and `mesh_root` is the same manifest
    while they hold their defaults, and no longer once one of them is set."""
    new = load_manifest(_write(tmp_path, GOOD))
    old = copy.deepcopy(new)
    for table in old["objects"]["sets"]:
        del table["kind"], table["mesh_root"]
    assert manifest_hash(old) == manifest_hash(new)
    Record(directory=tmp_path, manifest=old).check_manifest(new)
    new["objects"]["sets"][0]["kind"] = "acronym"
    assert manifest_hash(old) != manifest_hash(new)
    with pytest.raises(ManifestError, match="dataset of another manifest"):
        Record(directory=tmp_path, manifest=old).check_manifest(new)


def test_a_dataset_built_at_an_earlier_default_is_named_with_the_value_that_continues_it(tmp_path):
    """A record made when `scenes.speedups` defaulted to 1 is another manifest than today's
    (default 2), and the refusal names the value that continues it; stating it continues it."""
    new = load_manifest(_write(tmp_path, GOOD))
    old = copy.deepcopy(new)
    old["scenes"]["speedups"] = 1
    with pytest.raises(
        ManifestError, match=r"at another default of scenes\.speedups: state scenes\.speedups = 1"
    ):
        Record(directory=tmp_path, manifest=old).check_manifest(new)
    stated = load_manifest(_write(tmp_path, GOOD + "\n[scenes]\nspeedups = 1\n"))
    Record(directory=tmp_path, manifest=old).check_manifest(stated)
    # a record made before the key (it reads as 0) is named as before
    del old["scenes"]["speedups"]
    with pytest.raises(ManifestError, match=r"built before scenes\.speedups: state scenes\.speedups = 0"):
        Record(directory=tmp_path, manifest=old).check_manifest(new)


@pytest.mark.parametrize("name", ["quickstart.toml", "cpn-primitives.toml", "small.toml", "medium.toml"])
def test_shipped_manifests_are_valid(name):
    m = load_manifest(REPO / "manifests" / name)
    assert m["objects"]["sets"]
