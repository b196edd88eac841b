"""Benchmark of the single-mesh grasp analysis: speed and the free mask against python-fcl.

`python -m datagen.tools.bench.analyze` prints the figures; `run_benchmark()` returns them. Times are
CPU seconds of the process (`time.process_time`, all threads summed), so they are the cost on one
core even where a library would use more; the ray casts run with one thread. For wall-clock
figures to match, run with OMP_NUM_THREADS=MKL_NUM_THREADS=OPENBLAS_NUM_THREADS=1.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import open3d as o3d
import pybullet_data
import trimesh

from datagen.geometry.raycast import raycasting_scene
from datagen.grasps.antipodal import analyze_mesh, antipodal_score, contact_pairs
from datagen.grasps.approach import approach0, approach_frames
from datagen.grasps.check_tables import gripper_tables
from datagen.grasps.collision import collides_fcl
from datagen.grasps.free_mask import free_mask, prepare_gripper
from datagen.grasps.gripper import Gripper
from datagen.grasps.gripper_file import load_gripper
from datagen.timing import clocked


def _remeshed(mesh: trimesh.Trimesh, edge: float) -> trimesh.Trimesh:
    vertices, faces = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, edge)
    return trimesh.Trimesh(vertices, faces)


def benchmark_shapes() -> dict[str, trimesh.Trimesh]:
    """The shapes of the free-mask check, object frame, metres (≤ 3-4 mm edges)."""
    cup = trimesh.creation.revolve(
        [[0, 0], [0.04, 0], [0.04, 0.08], [0.035, 0.08], [0.035, 0.005], [0, 0.005]], sections=48
    )
    duck = trimesh.load(Path(pybullet_data.getDataPath()) / "duck.obj", force="mesh")
    duck.merge_vertices(merge_tex=True, merge_norm=True)
    duck.apply_scale(0.1 / duck.extents.max())
    return {
        "cube_40mm": _remeshed(trimesh.creation.box((0.04,) * 3), 0.004),
        "box_40x60x100mm": _remeshed(trimesh.creation.box((0.04, 0.06, 0.1)), 0.003),
        "cylinder_d50_h80mm": _remeshed(trimesh.creation.cylinder(0.025, 0.08, sections=48), 0.003),
        "sphere_d50mm": trimesh.creation.icosphere(4, 0.025),
        "cup_d80_h80mm": _remeshed(cup, 0.003),
        "duck_100mm": _remeshed(duck, 0.003),
    }


def _best(fn, repeat: int = 5) -> float:
    """Least CPU time (s) of `repeat` calls."""
    times = []
    for _ in range(repeat):
        start = time.process_time()
        fn()
        times.append(time.process_time() - start)
    return min(times)


def _cube_case(gripper: Gripper, num_approaches: int) -> dict:
    """The authors' 34 s case: a 40 mm cube subdivided to 4 mm edges, A approaches."""
    mesh = _remeshed(trimesh.creation.box((0.04,) * 3), 0.004)
    v, f, n = mesh.vertices, mesh.faces, mesh.vertex_normals
    pairs = contact_pairs(v, f, n)
    a0 = approach0(pairs["p2"] - pairs["p1"])
    rays = _best(lambda: contact_pairs(v, f, n))
    scoring = _best(lambda: antipodal_score(v, f, pairs["vertex"], pairs["face"], pairs["p1"], pairs["p2"]))
    collision = _best(lambda: free_mask(gripper, v, f, pairs["p1"], pairs["p2"], a0, num_approaches))
    total = _best(lambda: analyze_mesh(v, f, n, gripper, num_approaches=num_approaches))

    scene = raycasting_scene((v, f))
    rays_in = o3d.core.Tensor(np.c_[v - 1e-5 * n, -n].astype(np.float32))
    raw_rays = _best(lambda: scene.cast_rays(rays_in, nthreads=1))

    # python-fcl: one pose = the hand and both fingers against the object's BVH.
    rng = np.random.default_rng(0)
    sample = rng.choice(len(pairs["p1"]) * num_approaches, 2000, replace=False)
    frames = approach_frames(pairs["p1"], pairs["p2"], a0, num_approaches).reshape(-1, 4, 4)[sample]
    widths = np.repeat(pairs["width"], num_approaches)[sample]
    per_pose = _best(lambda: collides_fcl(gripper, v, f, frames, widths), repeat=2) / len(sample)
    poses = len(pairs["p1"]) * num_approaches
    return {
        "vertices": len(v),
        "pairs": len(pairs["p1"]),
        "approaches": num_approaches,
        "time_rays_s": rays,
        "time_scoring_s": scoring,
        "time_collision_s": collision,
        "time_total_s": total,
        "raw_ray_cast_s": raw_rays,
        "fcl_per_pose_us": per_pose * 1e6,
        "fcl_poses": poses,
        "fcl_extrapolated_s": per_pose * poses,
    }


def _throughput(grippers: dict[str, Gripper], num_approaches: int, rounds: int = 5) -> dict[str, dict]:
    """Pairs per second of the whole analysis on an ellipsoid of 10,242 vertices (70×50×40 mm),
    per gripper: the grippers take turns, `rounds` times, so that a shared machine's slow spells
    fall on all of them; each one's best round, and each round's time over the first gripper's."""
    mesh = trimesh.creation.icosphere(5, 1.0)
    mesh.apply_scale([0.035, 0.025, 0.02])
    times: dict[str, list[float]] = {name: [] for name in grippers}
    pairs = {}
    for _ in range(rounds):
        for name, gripper in grippers.items():
            _, cpu, result = clocked(
                analyze_mesh,
                mesh.vertices,
                mesh.faces,
                mesh.vertex_normals,
                gripper,
                num_approaches=num_approaches,
            )
            times[name].append(cpu)
            pairs[name] = result["counts"]["pairs"]
    first = np.array(next(iter(times.values())))
    return {
        name: {
            "vertices": len(mesh.vertices),
            "pairs": pairs[name],
            "time_s": min(t),
            "pairs_per_s": pairs[name] / min(t),
            "round_ratios": (np.array(t) / first).tolist(),
        }
        for name, t in times.items()
    }


def _conservativeness(gripper: Gripper, num_approaches: int, per_shape: int) -> dict:
    """Free mask against python-fcl on random (pair, approach) of each benchmark shape."""
    rng = np.random.default_rng(1)
    shapes, totals = {}, np.zeros(4, dtype=np.int64)
    for name, mesh in benchmark_shapes().items():
        v, f = mesh.vertices, mesh.faces
        result = analyze_mesh(v, f, mesh.vertex_normals, gripper, num_approaches=num_approaches)
        n = len(result["p1"])
        pick = rng.choice(n * num_approaches, min(per_shape, n * num_approaches), replace=False)
        pair, k = np.divmod(pick, num_approaches)
        p1, p2 = result["p1"][pair].astype(np.float64), result["p2"][pair].astype(np.float64)
        a = approach_frames(p1, p2, result["approach0"][pair].astype(np.float64), num_approaches)
        frames = a[np.arange(len(pick)), k]
        fcl_free = ~collides_fcl(gripper, v, f, frames, np.linalg.norm(p2 - p1, axis=1))
        ours = result["free"][pair, k]
        counts = np.array([len(pick), fcl_free.sum(), (ours & ~fcl_free).sum(), (~ours & fcl_free).sum()])
        totals += counts
        shapes[name] = {
            "vertices": len(v),
            "pairs": n,
            "checked": int(counts[0]),
            "fcl_free": int(counts[1]),
            "false_free": int(counts[2]),
            "false_collide": int(counts[3]),
        }
    checked, fcl_free, false_free, false_collide = (int(x) for x in totals)
    return {
        "shapes": shapes,
        "checked": checked,
        "false_free": false_free,
        "false_collide": false_collide,
        "false_free_rate": false_free / checked,
        "false_collide_rate": false_collide / checked,
        "false_collide_rate_of_fcl_free": false_collide / max(fcl_free, 1),
    }


def _gripper_benchmark(gripper: Gripper, num_approaches: int, per_shape: int) -> dict:
    """Cube timing split, 10k-vertex throughput and the fcl check of one gripper (CPU seconds)."""
    start = time.process_time()
    prepare_gripper(gripper, num_approaches)
    built = time.process_time() - start
    tables = gripper_tables(gripper, num_approaches)
    return {
        "gripper_tables_s": built,
        "gripper_tables_mb": sum(
            t.outer.nbytes + t.inner.nbytes for lv in tables.levels for c in lv for t in c
        )
        / 1e6,
        "colliders": len(tables.colliders),
        "cube": _cube_case(gripper, num_approaches),
        "fcl_check": _conservativeness(gripper, num_approaches, per_shape),
    }


GRIPPERS = ("panda", "robotiq_2f85")


def run_benchmark(num_approaches: int = 64, per_shape: int = 2000) -> dict:
    """Each built-in gripper's benchmark (`_gripper_benchmark`) and their ellipsoid throughputs
    (`_throughput`, taking turns), in the same run."""
    grippers = {name: load_gripper(name) for name in GRIPPERS}
    results = {name: _gripper_benchmark(g, num_approaches, per_shape) for name, g in grippers.items()}
    for name, e in _throughput(grippers, num_approaches).items():
        results[name]["ellipsoid"] = e
    return results


def format_benchmark(results: dict) -> str:
    """The benchmark as the text `datagen bench analyze` prints: each gripper, then their costs."""
    lines: list[str] = []
    for name, r in results.items():
        lines.append(f"== {name}")
        lines += _format_gripper(r)
    first, *others = results
    base = results[first]["ellipsoid"]
    for name in others:
        e = results[name]["ellipsoid"]
        ratio = (1 / e["pairs_per_s"]) / (1 / base["pairs_per_s"])
        rounds = np.array(e["round_ratios"])
        lines.append(
            f"analysis per pair, ellipsoid (best of {len(rounds)} rounds, taking turns): {name} "
            f"{1e3 / e['pairs_per_s']:.3f} ms, {first} {1e3 / base['pairs_per_s']:.3f} ms: {ratio:.2f}x "
            f"(round by round: median {np.median(rounds):.2f}x, {rounds.min():.2f}-{rounds.max():.2f}x)"
        )
    return "\n".join(lines)


def _format_gripper(r: dict) -> list[str]:
    lines: list[str] = []
    c, e, k = r["cube"], r["ellipsoid"], r["fcl_check"]
    lines.append(
        f"gripper tables (once per process): {r['gripper_tables_s']:.2f} s, {r['gripper_tables_mb']:.0f} MB, "
        f"{r['colliders']} colliders"
    )
    lines.append(f"40 mm cube: {c['vertices']} vertices, {c['pairs']} pairs, {c['approaches']} approaches")
    lines.append(
        f"  total {c['time_total_s'] * 1e3:.0f} ms = rays {c['time_rays_s'] * 1e3:.1f} + scoring "
        f"{c['time_scoring_s'] * 1e3:.1f} + collision {c['time_collision_s'] * 1e3:.0f} ms"
    )
    lines.append(f"  raw ray cast, one call with all rays: {c['raw_ray_cast_s'] * 1e3:.2f} ms")
    lines.append(
        f"  python-fcl: {c['fcl_per_pose_us']:.0f} us per pose × {c['fcl_poses']} poses = "
        f"{c['fcl_extrapolated_s']:.1f} s"
    )
    lines.append(
        f"ellipsoid: {e['vertices']} vertices, {e['pairs']} pairs in {e['time_s']:.2f} s = "
        f"{e['pairs_per_s']:.0f} pairs/s"
    )
    lines.append(f"free mask vs python-fcl on {k['checked']} random (pair, approach):")
    for name, s in k["shapes"].items():
        lines.append(
            f"  {name:20s} {s['vertices']:6d} vertices {s['checked']:5d} checked, "
            f"fcl free {s['fcl_free']:5d}, false free {s['false_free']}, false collide {s['false_collide']}"
        )
    lines.append(
        f"  false free {k['false_free']} ({k['false_free_rate']:.4%}), false collide {k['false_collide']} "
        f"({k['false_collide_rate']:.3%} of checked, {k['false_collide_rate_of_fcl_free']:.3%} of fcl-free)"
    )

    return lines


def main() -> None:
    print(format_benchmark(run_benchmark()))


if __name__ == "__main__":
    main()


def bench() -> str:
    """`datagen bench analyze`: the benchmark's table."""
    return format_benchmark(run_benchmark())
