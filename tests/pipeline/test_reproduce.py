"""`regenerate` checks what it reproduced: every item and shard against the record it repeats, the
differences by stage with a non-zero exit, and a tolerance for another CPU (docs/design.md,
"What regenerate promises"). The base is a copy of tests/fixtures/old_release, edited as a record
made on another machine would differ."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import DATAGEN

from datagen.pipeline.record import Record
from datagen.pipeline.registry import get_stage
from datagen.pipeline.reproduce import item_difference
from datagen.pipeline.shards import ShardReader, content_hashes, file_sha256, write_shard

FIXTURE = Path(__file__).resolve().parent.parent / "fixtures" / "old_release" / "dataset"


@pytest.fixture
def base(tmp_path: Path) -> Path:
    return Path(shutil.copytree(FIXTURE, tmp_path / "base"))


def _regenerate(base: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    command = [*DATAGEN, "regenerate", str(base / "dataset.json"), "--out", str(out), "--no-progress"]
    return subprocess.run([*command, *extra], capture_output=True, text=True, timeout=600)


def test_a_shard_whose_recorded_content_hash_differs_is_reported_with_exit_1(base, tmp_path):
    # the case measured from outside: one objects shard's recorded content hash changed, as a
    # record made on another machine would differ; regenerate used to say nothing and exit 0
    data = json.loads((base / "dataset.json").read_text())
    entry = next(s for s in data["shards"] if s["path"] == "objects/objects-00000.h5")
    entry["content_hash"] = "0" * 64
    (base / "dataset.json").write_text(json.dumps(data, indent=1))
    result = _regenerate(base, tmp_path / "r", "--stages", "objects")
    assert result.returncode == 1
    assert (
        "objects: 1 shard(s) with every item equal whose content hash differs from the record's "
        "(objects/objects-00000.h5)" in result.stderr
    )


def _rewrite(base: Path, stage: str, path: str, key: str, edit, inputs: str | None = None) -> None:
    """Rewrite item `key` of shard `path` of `base` as another machine might have written it:
    `edit(datasets)` changes its arrays in place, `inputs` (when given) replaces its input digest;
    the record follows the file."""
    spec = get_stage(stage)
    with ShardReader(base / path, spec.schema, spec.schema_version) as shard:
        attrs, items = shard.attrs, dict(shard)
    edit(items[key]["datasets"])
    if inputs is not None:
        attrs["item_inputs"] = json.dumps({**json.loads(attrs["item_inputs"]), key: inputs}, sort_keys=True)
    (base / path).unlink()
    write_shard(base / path, group=spec.group, items=items, attrs=attrs)
    data = json.loads((base / "dataset.json").read_text())
    entry = next(s for s in data["shards"] if s["path"] == path)
    entry["content_hash"], entry["item_hashes"] = content_hashes(base / path)
    entry["sha256"], entry["size"] = file_sha256(base / path), (base / path).stat().st_size
    (base / "dataset.json").write_text(json.dumps(data, indent=1))


def _perturb(base: Path, path: str, key: str, flips: int, shift: float) -> None:
    """An analyze item of `base` with its first `flips` labels inverted and its contacts p2
    moved by `shift` (m)."""

    def edit(item: dict) -> None:
        item["label"][:flips] = ~item["label"][:flips]
        item["p2"] = item["p2"] + shift

    _rewrite(base, "analyze", path, key, edit)


def test_differing_items_are_listed_by_stage_and_measured_against_the_tolerance(base, tmp_path):
    record = Record.load(base)
    (entry,) = [s for s in record.stage_shards("analyze") if s["index"] == 1]
    (key,) = entry["items"]
    flags = _flags(base)
    _perturb(base, entry["path"], key, flips=2, shift=1e-6)

    strict = _regenerate(base, tmp_path / "strict", "--stages", "objects,analyze")
    assert strict.returncode == 1
    lines = strict.stderr.splitlines()
    assert "regenerate: 1 of 4 items differ" in strict.stderr  # 2 objects, 2 analyzed
    (row,) = [line for line in lines if line.startswith("  analyze: 1 of 2 items differ")]
    assert key in row
    measured = lines[lines.index(row) + 1]
    assert (
        f"flags (labels, masks) agree on {100 * (flags - 2) / flags:.2f}% ({flags - 2} of {flags})"
        in measured
    )
    largest = float(measured.split("largest numeric difference ")[1].split()[0])
    assert largest == pytest.approx(1e-6, rel=0.01) and f"({key} p2)" in measured
    # another CPU: accepted within a tolerance the flags meet, refused by one they do not
    loose = _regenerate(base, tmp_path / "loose", "--stages", "objects,analyze", "--tolerance", "0.99")
    assert loose.returncode == 0, loose.stderr
    assert "within the tolerance 0.99" in loose.stdout
    tight = _regenerate(base, tmp_path / "tight", "--stages", "objects,analyze", "--tolerance", "1")
    assert tight.returncode == 1 and "not within the tolerance 1" in tight.stderr


def _flags(base: Path) -> int:
    """The elements of every boolean array (labels, free masks) of the analyzed objects."""
    total = 0
    for entry in Record.load(base).stage_shards("analyze"):
        with ShardReader(base / entry["path"], "datagen.grasps", 1) as shard:
            total += sum(a.size for _, item in shard for a in item["datasets"].values() if a.dtype == bool)
    return total


def test_without_the_base_shards_the_differences_are_not_measured_and_not_accepted(base, tmp_path):
    record = Record.load(base)
    (entry,) = [s for s in record.stage_shards("analyze") if s["index"] == 0]
    _perturb(base, entry["path"], entry["items"][0], flips=0, shift=1e-6)
    (base / entry["path"]).unlink()  # a record copied without its shards
    result = _regenerate(base, tmp_path / "r", "--stages", "objects,analyze", "--tolerance", "0.5")
    assert result.returncode == 1
    assert "not compared array by array: the base's shards are not at hand" in result.stderr


def test_item_difference_counts_flags_and_the_largest_difference_and_names_changed_layouts():
    a = {
        "datasets": {"label": np.zeros(10, bool), "p": np.zeros((4, 3)), "faces": np.zeros((2, 3), np.int32)},
        "attrs": {"mass": 0.1, "set": "prims"},
    }
    b = {
        "datasets": {
            "label": np.r_[np.ones(2, bool), np.zeros(8, bool)],
            "p": np.full((4, 3), -0.5),
            "faces": np.zeros((3, 3), np.int32),
        },
        "attrs": {"mass": 0.25, "set": "other"},
    }
    diff = item_difference(a, b)
    assert diff["structural"] == ["faces"] and diff["flags_differing"] == 2
    assert diff["largest"] == (0.5, "p") and diff["attributes"] == ["set"]
    assert item_difference(a, a) == {
        "structural": [],
        "flags_differing": 0,
        "largest": (0.0, ""),
        "attributes": [],
    }


def test_an_item_whose_inputs_differed_is_listed_downstream_and_not_judged(base, tmp_path):
    # a sample mined from a scene that settled otherwise on the other machine: its arrays differ in
    # shape, but the difference is its scene's, judged there; alone it does not fail the tolerance
    record = Record.load(base)
    entry = min(record.stage_shards("mine"), key=lambda s: s["index"])
    (key,) = entry["items"]

    def fewer_pairs(item: dict) -> None:
        for name in ("p1", "p2", "p1_voxel", "p2_voxel", "label", "pattern"):
            item[name] = item[name][1:]

    _rewrite(base, "mine", entry["path"], key, fewer_pairs, inputs="0" * 64)
    result = _regenerate(base, tmp_path / "r", "--tolerance", "0.99")
    assert result.returncode == 0, result.stderr
    assert f"  mine: 1 of 2 items differ: {key}" in result.stdout
    assert f"1 downstream of differing inputs, not judged ({key})" in result.stdout
    # without the tolerance it is a difference like any other
    strict = _regenerate(base, tmp_path / "s")
    assert strict.returncode == 1 and f"  mine: 1 of 2 items differ: {key}" in strict.stderr


@pytest.mark.parametrize("naming", ["package", "absolute"])
def test_a_record_made_by_another_install_regenerates_exactly(tmp_path, monkeypatch, naming):
    # a built-in mesh is named inside its package ("package"), or, as releases before did, by its
    # absolute path in the install that built it ("absolute"); built by another install whose
    # pybullet_data is then gone, the record regenerates here with the same content, and a run
    # and `datagen status` find nothing changed
    import pybullet_data

    import datagen.objects.sources as sources
    from datagen.pipeline.manifest import load_manifest
    from datagen.pipeline.runner import run

    other = tmp_path / "elsewhere" / "site-packages" / "pybullet_data"
    here = Path(pybullet_data.getDataPath()) / "random_urdfs" / "000"
    shutil.copytree(here, other / "random_urdfs" / "000")
    path = tmp_path / "m.toml"
    path.write_text(
        '[dataset]\nname = "moved"\nseed = 3\nstages = ["objects"]\n\n'
        '[[objects.sets]]\nname = "proc"\nbuiltin = "procedural"\nlimit = 1\n'
    )
    with monkeypatch.context() as m:
        m.setattr(sources, "pybullet_data_dir", lambda: other)
        if naming == "absolute":
            m.setattr(sources, "_package_name", lambda relative: str(other / relative))
        run(load_manifest(path), tmp_path / "d", progress=False)
    shutil.rmtree(tmp_path / "elsewhere")
    [[name, sha]] = Record.load(tmp_path / "d").plan["objects"]["sources"]["proc.random_000"]
    expected = "pybullet_data/random_urdfs/000/000.obj"
    assert name == (expected if naming == "package" else str(other / "random_urdfs" / "000" / "000.obj"))
    assert sha == file_sha256(here / "000.obj")
    result = _regenerate(tmp_path / "d", tmp_path / "r")
    assert result.returncode == 0 and "exactly (1 items of objects" in result.stdout, result.stderr
    status = subprocess.run([*DATAGEN, "status", str(tmp_path / "d")], capture_output=True, text=True)
    assert status.returncode == 0 and "changed" not in status.stdout, status.stdout
    command = [*DATAGEN, "run", str(path), "--out", str(tmp_path / "d"), "--no-progress"]
    assert "nothing to do" in subprocess.run(command, capture_output=True, text=True).stdout
    # the record lost: its shards are adopted as they are, the record naming what they name
    shard = tmp_path / "d" / "objects" / "objects-00000.h5"
    stamp = shard.stat().st_mtime_ns
    (tmp_path / "d" / "dataset.json").unlink()
    rebuilt = subprocess.run([*command, "--rebuild-record"], capture_output=True, text=True)
    assert rebuilt.returncode == 0 and shard.stat().st_mtime_ns == stamp, rebuilt.stderr
    assert Record.load(tmp_path / "d").plan["objects"]["sources"]["proc.random_000"] == [[name, sha]]
