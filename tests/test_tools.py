"""The look-inside tools on the quickstart data: `ls`, `show --key`, `export` (GLB, PLY), CLI help."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from datagen.cli.main import build_parser, main

from datagen import __version__
from datagen.errors import DatagenError
from datagen.listing import PATTERN_NAMES, list_items
from datagen.preview import readable_pairs
from datagen.record import Record
from datagen.show import export_scene, read_item, scene_pairs, show
from datagen.stats import iter_items


def test_ls_lists_every_key_of_the_record(quickstart, capsys):
    out, manifest, _ = quickstart
    record = Record.load(out)
    rows = list(list_items(out))
    for stage in manifest["dataset"]["stages"]:
        listed = {r["key"]: r for r in rows if r["stage"] == stage}
        ok = {k for s in record.stage_shards(stage) for k in s["items"]}
        skipped = {k for s in record.stage_shards(stage) for k in s.get("skipped", {})}
        failed = {f["key"] for f in record.stage_failed(stage)}
        assert set(listed) == ok | skipped | failed
        assert sum(r["stage"] == stage for r in rows) == len(listed)  # each key once
        assert {k for k, r in listed.items() if r["state"] == "ok"} == ok
        assert {k for k, r in listed.items() if r["state"] == "skipped"} == skipped
    # the samples' pattern counts are those stored
    for key, item in iter_items(record, "mine"):
        row = next(r for r in rows if r["stage"] == "mine" and r["key"] == key)
        counts = np.bincount(item["datasets"]["pattern"], minlength=4)
        assert [row[name] for name in PATTERN_NAMES] == counts.tolist()
        assert row["split"] == item["attrs"]["split"] and row["pairs"] == counts.sum()
    # the CLI's JSON is the same rows, a directory name selects its stage
    assert main(["ls", str(out), "samples", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == [r for r in rows if r["stage"] == "mine"]
    assert main(["ls", str(out), "nope"]) == 2
    assert "unknown stage 'nope'" in capsys.readouterr().err


def test_export_glb_names_objects_by_key_and_round_trips_pair_extras(quickstart, tmp_path):
    out, _, _ = quickstart
    record = Record.load(out)
    scene_id = sorted(record.item_locations("scenes"))[-1]
    scene = read_item(record, "scenes", scene_id)["datasets"]
    glb, ply = export_scene(out, scene_id, glb=tmp_path / "s.glb", ply=tmp_path / "s.ply")
    loaded = trimesh.load(glb, force="scene")
    keys = [k.decode() for k in scene["object_ids"]]
    assert set(keys) | {"tray"} == {n for n in loaded.graph.nodes_geometry if not n.startswith("pair_")}
    pairs = scene_pairs(record, scene_id, scene)
    assert len(pairs["label"]) == len(scene["label"]) > 0
    for j in range(len(pairs["label"])):
        extras = loaded.geometry[loaded.graph[f"pair_{j}"][1]].metadata
        assert extras["label"] == bool(scene["label"][j])
        assert extras["pattern"] == int(pairs["pattern"][j])
        assert extras["width"] == pytest.approx(np.linalg.norm(scene["p2"][j] - scene["p1"][j]), rel=1e-6)
        assert extras["score"] == pytest.approx(float(pairs["score"][j]))
    # scene pairs: pattern 0 exactly where labelled, 1 where physics failed; scores from the analysis
    assert np.array_equal(pairs["pattern"] == 0, scene["label"])
    assert np.array_equal(pairs["pattern"] == 1, scene["physics"] != 1)
    first = scene["pair_object"] == 0
    grasps = read_item(record, "analyze", keys[0])["datasets"]
    assert np.array_equal(pairs["score"][first], grasps["score"][scene["pair_index"][first]])
    # the PLY: 2N points, p1s then p2s, with the same attributes
    raw = trimesh.load(ply).metadata["_ply_raw"]["vertex"]["data"]
    n = len(pairs["label"])
    assert len(raw) == 2 * n
    np.testing.assert_allclose(np.column_stack([raw["x"], raw["y"], raw["z"]])[n:], scene["p2"], atol=1e-7)
    assert raw["contact"].tolist() == [1] * n + [2] * n and raw["pair"][:n].tolist() == list(range(n))
    assert np.array_equal(raw["pattern"][:n], pairs["pattern"])
    assert np.array_equal(raw["label"][n:].astype(bool), pairs["label"])


def test_export_of_a_snapshot_carries_the_mined_patterns(quickstart, tmp_path):
    out, _, _ = quickstart
    record = Record.load(out)
    key, sample = next(iter_items(record, "mine"))
    scene_id, k = sample["attrs"]["scene_id"], sample["attrs"]["snapshot"]
    scene = read_item(record, "scenes", scene_id)["datasets"]
    pairs = scene_pairs(record, scene_id, scene, snapshot=k)
    assert np.array_equal(pairs["pattern"], sample["datasets"]["pattern"])
    # re-matched pairs were never scored by the analysis; every other pair was
    assert np.array_equal(np.isnan(pairs["score"]), pairs["pattern"] == 3)
    (glb,) = export_scene(out, scene_id, glb=tmp_path / "k.glb", snapshot=k)
    loaded = trimesh.load(glb, force="scene")
    patterns = [
        loaded.geometry[loaded.graph[f"pair_{j}"][1]].metadata["pattern"] for j in range(len(pairs["p1"]))
    ]
    assert patterns == pairs["pattern"].tolist()
    with pytest.raises(DatagenError, match="datagen ls"):
        export_scene(out, "scene_999999", glb=tmp_path / "x.glb")


def test_show_by_key_reaches_household_objects(quickstart, tmp_path):
    out, _, _ = quickstart
    household = sorted(k for k in Record.load(out).item_locations("objects") if k.startswith("household."))
    paths = show(out, tmp_path, keys=[household[0]])
    assert [p.name for p in paths] == [f"object_{household[0]}.png"] and paths[0].stat().st_size > 10_000
    # without keys, every set gets its turn
    default = show(out, tmp_path / "default", objects=2, scenes=0)
    assert {p.name.split(".")[0] for p in default} == {"object_primitives", "object_household"}
    with pytest.raises(DatagenError, match="datagen ls"):
        show(out, tmp_path, keys=["no.such"])


def test_readable_pairs_keep_the_top_scores():
    rng = np.random.default_rng(0)
    score = rng.random(500)
    pick, n_top = readable_pairs(500, score, 60, np.random.default_rng(1))
    assert len(pick) == 60 and n_top == 20 and np.all(np.diff(pick) > 0)
    assert set(np.argsort(-score)[:20]) <= set(pick)
    again, _ = readable_pairs(500, score, 60, np.random.default_rng(1))
    assert np.array_equal(pick, again)
    assert np.array_equal(readable_pairs(10, score[:10], 60, rng)[0], np.arange(10))


def test_cli_version_and_defaults_in_help(capsys):
    with pytest.raises(SystemExit):
        main(["--version"])
    assert capsys.readouterr().out.strip() == f"datagen {__version__}"
    parser = build_parser()
    commands = parser._subparsers._group_actions[0].choices
    assert "(default: 1)" in " ".join(commands["run"].format_help().split())  # --jobs
    for name, command in commands.items():  # every positional argument says what it is
        for action in command._positionals._group_actions:
            assert action.help, f"{name} {action.dest}"


def test_importing_the_simulation_prints_no_pybullet_banner():
    done = subprocess.run(
        [sys.executable, "-c", "import datagen.scene_sim, datagen.cameras"], capture_output=True, text=True
    )
    assert done.returncode == 0 and "pybullet build time" not in done.stdout + done.stderr
