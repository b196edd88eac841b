"""Throughput benchmark and physics calibration of the grasp trials (`datagen.trials`).

- `run_benchmark()` / `format_benchmark()`: trials per second per core on primitives and on a
  30-part convex decomposition, and the speed-up of 2 worker processes (and of 2 rollout
  threads) over 1.
- `run_calibration()` / `format_calibration()`: success rates of analytic positives, analytic
  negatives and friction-limited (Coulomb) cases on primitives of the paper's sizes under
  cone × impratio × noslip × timestep; the table behind `PhysicsProfile`'s defaults.

``python -m datagen.bench_validate [bench|calibrate]`` prints either. Every input is generated
deterministically (fixed seeds), so two runs simulate the same trials.
"""

from __future__ import annotations

import itertools
import math
import os
import sys
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from datagen.physics import HandSpec, ObjectSpec, PhysicsProfile
from datagen.trials import REASONS, TrialProtocol, run_trials

__all__ = [
    "CalibrationCase",
    "calibration_cases",
    "calibration_configs",
    "format_benchmark",
    "format_calibration",
    "mesh_object",
    "run_benchmark",
    "run_calibration",
]

Grasps = tuple[np.ndarray, np.ndarray, np.ndarray]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _perpendicular(g: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Unit vectors ⊥ g [M,3], at `angle` [M] (rad) about g from a fixed reference."""
    ref = np.where(np.abs(g[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    u = _unit(np.cross(g, ref))
    w = np.cross(g, u)
    return np.cos(angle)[:, None] * u + np.sin(angle)[:, None] * w


def _stack(rows: list[tuple[Any, Any, Any]]) -> Grasps:
    p1, p2, a = zip(*rows, strict=True)
    return np.asarray(p1, float), np.asarray(p2, float), np.asarray(a, float)


# ---------------------------------------------------------------------------- calibration cases


@dataclass(frozen=True, eq=False)
class CalibrationCase:
    """Trials of one object with the outcome physics should give (`kind`: positive | negative | coulomb)."""

    name: str
    kind: str
    obj: ObjectSpec
    grasps: Grasps
    expected: bool


def _box_positives(size: np.ndarray, rng: np.random.Generator, n: int, centred: bool = False) -> Grasps:
    """Grasps through opposite faces (near their centres), the hand coming from a third face.

    The closing axis i needs size_i + margin ≤ max opening; the approach axis j one the palm can
    straddle: the fingertip centre e sits 6-30 mm inside the hand-side face (the palm is 37.5 mm
    behind e), so the open hand is free of the box. `centred`: e at the box centre.
    """
    rows = []
    axes = [i for i in range(3) if size[i] + 0.02 <= 0.08]
    for k in range(n):
        i = axes[k % len(axes)]
        others = [a for a in range(3) if a != i and size[a] <= 0.07] or [a for a in range(3) if a != i]
        j = others[(k // len(axes)) % len(others)]
        k3 = 3 - i - j
        side = 1.0 if rng.random() < 0.5 else -1.0  # the hand is on the ±j side, a = -side·e_j
        depth = size[j] / 2 if centred else rng.uniform(0.006, max(0.006, min(0.03, size[j] / 2)))
        c = np.zeros(3)
        c[j] = side * (size[j] / 2 - depth)
        c[k3] = 0.0 if centred else rng.uniform(-0.2, 0.2) * size[k3]
        p1, p2 = c.copy(), c.copy()
        p1[i], p2[i] = -size[i] / 2, size[i] / 2
        a = np.zeros(3)
        a[j] = -side
        rows.append((p1, p2, a))
    return _stack(rows)


def _box_negatives(size: np.ndarray, rng: np.random.Generator, n: int) -> Grasps:
    """Grasps across an edge: contacts on two adjacent faces i, j (antipodal score ≤ 0.5).

    The hand comes along the third axis k3 from the side of the smaller extent, e 6-30 mm inside.
    """
    rows = []
    pairs = [(i, j) for i in range(3) for j in range(3) if i != j and size[3 - i - j] <= 0.07]
    k = 0
    while len(rows) < n:
        i, j = pairs[k % len(pairs)]
        k += 1
        k3 = 3 - i - j
        si, sj = (1.0 if rng.random() < 0.5 else -1.0), (1.0 if rng.random() < 0.5 else -1.0)
        p1, p2 = np.zeros(3), np.zeros(3)
        p1[i] = -si * size[i] / 2  # on face -si·i, near the edge it shares with face +sj·j
        p1[j] = sj * rng.uniform(0.1, 0.4) * size[j]
        p2[j] = sj * size[j] / 2
        p2[i] = -si * rng.uniform(0.1, 0.4) * size[i]
        if np.linalg.norm(p2 - p1) + 0.02 > 0.08:  # wider than the hand opens
            continue
        side = 1.0 if rng.random() < 0.5 else -1.0
        depth = rng.uniform(0.006, max(0.006, min(0.03, size[k3] / 2)))
        p1[k3] = p2[k3] = side * (size[k3] / 2 - depth)
        a = np.zeros(3)
        a[k3] = -side
        rows.append((p1, p2, a))
    return _stack(rows)


def _sphere_grasps(r: float, rng: np.random.Generator, n: int) -> Grasps:
    """Chords through the centre of a sphere (antipodal), random approach ⊥ g."""
    d = _unit(rng.normal(size=(n, 3)))
    return -r * d, r * d, _perpendicular(d, rng.uniform(0, 2 * np.pi, n))


def _analysis_positives(primitive: dict, rng: np.random.Generator, n: int) -> Grasps:
    """`n` analytic positives of a primitive as the dataset tries them: pairs labelled positive
    by `datagen.antipodal.analyze_mesh` on its 3 mm mesh (the Panda), each at one of its free
    approaches."""
    from datagen.antipodal import analyze_mesh
    from datagen.approach import approach_vector
    from datagen.gripper import load_gripper
    from datagen.primitives import primitive_mesh

    mesh = primitive_mesh(primitive, 0.003)
    r = analyze_mesh(mesh.vertices, mesh.faces, mesh.vertex_normals, load_gripper("panda"))
    pos = rng.choice(np.flatnonzero(r["label"]), n, replace=False)
    k = np.array([rng.choice(np.flatnonzero(r["free"][i])) for i in pos])
    p1, p2 = r["p1"][pos].astype(np.float64), r["p2"][pos].astype(np.float64)
    return p1, p2, approach_vector(p2 - p1, r["approach0"][pos], k, r["free"].shape[1])


def _wedge_offset(r: float, alpha: float, pad_rim: float | None = None) -> float:
    """Offset δ of a chord towards the hand at which the pad's rim meets the surface at angle α.

    The chord's object centre lies δ beyond e along the approach; flat pads reach `pad_rim`
    (default: the tip-side rim of `HandSpec()`'s pad, 6.6 mm) beyond e along the approach, so for
    δ > pad_rim the sphere (or cylinder side) touches the pad's rim, where its normal is α off g
    with sin α = (δ - pad_rim) / r. Coulomb: the squeeze pushes it out iff tan α > μ.
    """
    rim = float(HandSpec().pad.hi[2]) if pad_rim is None else pad_rim
    return rim + r * math.sin(alpha)


def _chord_grasps(r: float, delta: float, rng: np.random.Generator, n: int, axis_z: bool) -> Grasps:
    """Chords at distance δ from the centre (sphere) or axis (cylinder, z-axis), offset towards
    the hand: the approach points from the chord towards the centre/axis."""
    if axis_z:
        phi = rng.uniform(0, 2 * np.pi, n)
        g = np.stack([np.cos(phi), np.sin(phi), np.zeros(n)], 1)
        side = np.stack([-np.sin(phi), np.cos(phi), np.zeros(n)], 1)
        base = np.stack([np.zeros(n), np.zeros(n), rng.uniform(-0.01, 0.01, n)], 1)
    else:
        g = _unit(rng.normal(size=(n, 3)))
        side = _perpendicular(g, rng.uniform(0, 2 * np.pi, n))
        base = np.zeros((n, 3))
    half = math.sqrt(r * r - delta * delta)
    c = base + delta * side
    return c - half * g, c + half * g, -side


def _cylinder_grasps(r: float, h: float, rng: np.random.Generator, n: int) -> Grasps:
    """Side grasps through the axis, the hand coming horizontally."""
    rows = []
    for _ in range(n):
        phi = rng.uniform(0, 2 * np.pi)
        g = np.array([math.cos(phi), math.sin(phi), 0.0])
        t = np.array([-g[1], g[0], 0.0])
        c = np.array([0.0, 0.0, rng.uniform(-0.25, 0.25) * h])
        rows.append((c - r * g, c + r * g, t if rng.random() < 0.5 else -t))
    return _stack(rows)


def _cylinder_rim_grasps(r: float, h: float, rng: np.random.Generator, n: int) -> Grasps:
    """Across the rim: one contact on a cap near its edge, the other on the side below it."""
    rows = []
    for _ in range(n):
        phi = rng.uniform(0, 2 * np.pi)
        radial = np.array([math.cos(phi), math.sin(phi), 0.0])
        cap = 1.0 if rng.random() < 0.5 else -1.0
        p1 = rng.uniform(0.2, 0.6) * r * -radial + np.array([0, 0, cap * h / 2])
        p2 = r * radial + np.array([0, 0, cap * (h / 2 - rng.uniform(0.2, 0.6) * 2 * r)])
        a = np.array([-radial[1], radial[0], 0.0])  # horizontal, ⊥ the (radial, z) plane of g
        rows.append((p1, p2, a if rng.random() < 0.5 else -a))
    return _stack(rows)


def calibration_cases(n: int = 8, seed: int = 2022) -> list[CalibrationCase]:
    """Primitives of the paper's sizes (§6.1) with the outcome rigid-body Coulomb physics gives.

    - positive: opposite-face grasps of boxes (cubes 2 and 3 cm, box 3×7.5×12 cm, thin strip
      1×1×8 cm), chords through the centre of spheres (Ø 3, 5.9 cm), side grasps through the axis
      of cylinders (Ø 4 cm, thin Ø 1 cm), and the grasp analysis' own positives on ellipsoids of
      3×3.3×3.6 and 4×6×8 cm (off-centre chords within the 15° cones): must hold.
    - negative: analytic negatives across edges (adjacent box faces, cylinder cap-to-side, score
      ≤ 0.5): must fail (the pads squeeze them out or turn them).
    - wedge: μ = 0.3 sphere (Ø 5.9) and cylinder (Ø 6) chords offset towards the hand so the pad
      rim meets the surface at α = 8.5° (tan α = μ/2: holds) or 31° (tan α = 2μ: squeezed out).
    - coulomb: a 5 cm steel cube (0.98 kg) grasped at its centre with μ set so the pads' friction
      bound 2 μ F_max is 0.8× (fails) or 2.5× (holds) its weight under the 1 g loads.
    """
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    cases: list[CalibrationCase] = []

    def add(name: str, kind: str, obj: ObjectSpec, grasps: Grasps, expected: bool) -> None:
        cases.append(CalibrationCase(name, kind, obj, grasps, expected))

    boxes = {
        "cube20": [0.02] * 3,
        "cube30": [0.03] * 3,
        "box30x75x120": [0.03, 0.075, 0.12],
        "strip10x80": [0.01, 0.01, 0.08],
    }
    for name, size in boxes.items():
        s = np.asarray(size)
        obj = ObjectSpec.from_primitive({"type": "box", "size": size})
        add(f"{name}+", "positive", obj, _box_positives(s, rng, n), True)
        if name in ("cube30", "box30x75x120"):
            add(f"{name}-", "negative", obj, _box_negatives(s, rng, n), False)
    for name, r in {"sphere30": 0.015, "sphere59": 0.0295}.items():
        add(
            f"{name}+",
            "positive",
            ObjectSpec.from_primitive({"type": "sphere", "radius": r}),
            _sphere_grasps(r, rng, n),
            True,
        )
    for name, radii in {"ell30x33x36": [0.015, 0.0165, 0.018], "ell40x60x80": [0.02, 0.03, 0.04]}.items():
        prim = {"type": "ellipsoid", "radii": radii}
        add(f"{name}+", "positive", ObjectSpec.from_primitive(prim), _analysis_positives(prim, rng, n), True)
    for name, (r, h) in {"cyl40x100": (0.02, 0.10), "cyl10x80": (0.005, 0.08)}.items():
        obj = ObjectSpec.from_primitive({"type": "cylinder", "radius": r, "height": h})
        add(f"{name}+", "positive", obj, _cylinder_grasps(r, h, rng, n), True)
        if r > 0.01:
            add(f"{name}-", "negative", obj, _cylinder_rim_grasps(r, h, rng, n), False)
    mu = 0.3
    for tan_ratio, holds in ((0.5, True), (2.0, False)):
        alpha = math.atan(tan_ratio * mu)
        sph = ObjectSpec.from_primitive({"type": "sphere", "radius": 0.0295}, friction=mu)
        add(
            f"sphere59 wedge{tan_ratio:g}μ",
            "wedge",
            sph,
            _chord_grasps(0.0295, _wedge_offset(0.0295, alpha), rng, n, False),
            holds,
        )
        cyl = ObjectSpec.from_primitive({"type": "cylinder", "radius": 0.03, "height": 0.1}, friction=mu)
        add(
            f"cyl60 wedge{tan_ratio:g}μ",
            "wedge",
            cyl,
            _chord_grasps(0.03, _wedge_offset(0.03, alpha), rng, n, True),
            holds,
        )
    steel = 7850.0
    mass = steel * 0.05**3
    for ratio, holds in ((0.8, False), (2.5, True)):
        mu = ratio * mass * 9.81 / (2 * 70.0)
        obj = ObjectSpec.from_primitive(
            {"type": "box", "size": [0.05, 0.05, 0.05]}, density=steel, friction=mu
        )
        add(
            f"steel50 x{ratio:g}",
            "coulomb",
            obj,
            _box_positives(np.array([0.05] * 3), rng, n, centred=True),
            holds,
        )
    return cases


def calibration_configs() -> list[tuple[str, PhysicsProfile]]:
    """cone × impratio × noslip × timestep, around the `PhysicsProfile` defaults."""
    out = []
    for cone, imp, noslip, dt in itertools.product(
        ("pyramidal", "elliptic"), (1.0, 10.0, 30.0), (0, 10), (0.001, 0.002, 0.003, 0.004)
    ):
        p = replace(PhysicsProfile(), cone=cone, impratio=imp, noslip_iterations=noslip, timestep=dt)
        out.append((f"{cone[:4]} imp{imp:g} noslip{noslip} dt{dt * 1e3:g}ms", p))
    return out


def run_calibration(
    configs: list[tuple[str, PhysicsProfile]] | None = None,
    cases: list[CalibrationCase] | None = None,
    protocol: TrialProtocol | None = None,
    verbose: bool = False,
) -> dict[str, Any]:
    """Success rates per config: {"configs": [{name, profile, positive, negative, coulomb_ok, ...}]}.

    Rates are over simulated trials (pregrasp collisions excluded, counted apart); `agreement`
    is the fraction of trials whose outcome equals the expected one.
    """
    configs = configs or calibration_configs()
    cases = cases or calibration_cases()
    rows = []
    for name, prof in configs:
        t0 = time.perf_counter()
        stats: dict[str, list[int]] = {k: [0, 0] for k in ("positive", "negative", "wedge", "coulomb")}
        creep: list[float] = []
        pen: list[float] = []
        reasons = np.zeros(len(REASONS), int)
        per_case = {}
        n_pregrasp = 0
        for case in cases:
            r = run_trials(case.obj, case.grasps, prof, protocol)
            ran = ~r["pregrasp_collision"]
            n_pregrasp += int((~ran).sum())
            reasons += np.bincount(r["reason"], minlength=len(REASONS))
            ok = r["success"][ran] == case.expected
            bucket = stats[case.kind]
            bucket[0] += int(ok.sum())
            bucket[1] += int(ran.sum())
            per_case[case.name] = (int(r["success"][ran].sum()), int(ran.sum()))
            if case.kind == "positive":
                creep.extend(r["shaking_linear"][r["success"]].tolist())
                pen.extend(r["penetration"][np.isfinite(r["penetration"])].tolist())
        elapsed = time.perf_counter() - t0
        row = {
            "name": name,
            "profile": prof.as_dict(),
            "seconds": elapsed,
            "pregrasp": n_pregrasp,
            "reasons": dict(zip(REASONS, reasons.tolist(), strict=True)),
            "cases": per_case,
        }
        for kind, (good, total) in stats.items():
            row[f"{kind}_n"] = total
            row[f"{kind}_agree"] = good / total if total else float("nan")
        row["creep_mm"] = 1e3 * float(np.median(creep)) if creep else float("nan")
        row["creep_max_mm"] = 1e3 * float(np.max(creep)) if creep else float("nan")
        row["penetration_max_mm"] = 1e3 * float(np.max(pen)) if pen else float("nan")
        pos, neg = stats["positive"], stats["negative"]
        row["positive_success"] = pos[0] / pos[1] if pos[1] else float("nan")
        row["negative_success"] = 1 - neg[0] / neg[1] if neg[1] else float("nan")
        rows.append(row)
        if verbose:
            print(_calib_line(row), flush=True)
    return {"configs": rows, "cases": [(c.name, c.kind, len(c.grasps[0])) for c in cases]}


def _calib_line(r: dict[str, Any]) -> str:
    return (
        f"| {r['name']:<30} | {r['positive_success']:5.0%} | {r['negative_success']:5.0%} | "
        f"{r['wedge_agree']:5.0%} | {r['coulomb_agree']:5.0%} | "
        f"{r['creep_mm']:5.2f} / {r['creep_max_mm']:5.2f} | "
        f"{r['penetration_max_mm']:4.2f} | {r['seconds']:5.1f} |"
    )


def format_calibration(d: dict[str, Any]) -> str:
    """Markdown tables: per config, then successes per case."""
    head = (
        "| config | positives held | negatives held | wedge right | coulomb right | "
        "slip of held positives, median / max (mm) | max pad penetration, positives (mm) | s |\n"
        "|---|---|---|---|---|---|---|---|"
    )
    lines = [head] + [_calib_line(r) for r in d["configs"]]
    names = [c[0] for c in d["cases"]]
    lines += [
        "",
        "Successes / simulated trials per case (pregrasp collisions left out):",
        "",
        "| config | " + " | ".join(names) + " |",
        "|---" * (len(names) + 1) + "|",
    ]
    for r in d["configs"]:
        lines.append(
            f"| {r['name']} | " + " | ".join(f"{r['cases'][n][0]}/{r['cases'][n][1]}" for n in names) + " |"
        )
    return "\n".join(lines)


# ---------------------------------------------------------------------------- benchmark


def mesh_object(
    n_parts: int = 30, seed: int = 7, radii: tuple[float, float, float] = (0.025, 0.03, 0.05)
) -> ObjectSpec:
    """An ellipsoid cut into `n_parts` convex Voronoi cells (a stand-in for a V-HACD result).

    Deterministic. The analysis mesh is the hull of all cell vertices (watertight).
    """
    import trimesh

    rng = np.random.default_rng(np.random.SeedSequence(seed))
    radii_a = np.asarray(radii)
    pts = _unit(rng.normal(size=(3000, 3))) * rng.random((3000, 1)) ** (1 / 3)
    surf = _unit(rng.normal(size=(1200, 3)))
    pts = np.concatenate([pts, surf]) * radii_a
    seeds = pts[rng.choice(len(pts), n_parts, replace=False)]
    label = np.argmin(((pts[:, None, :] - seeds[None]) ** 2).sum(-1), axis=1)
    parts = []
    for k in range(n_parts):
        cell = pts[label == k]
        hull = trimesh.convex.convex_hull(cell)
        parts.append(np.asarray(hull.vertices, np.float32))
    whole = trimesh.convex.convex_hull(np.concatenate(parts))
    return ObjectSpec.from_parts(
        parts,
        vertices=np.asarray(whole.vertices, np.float32),
        faces=np.asarray(whole.faces, np.int32),
        name=f"voronoi{n_parts}",
    )


def _mesh_grasps(obj: ObjectSpec, n: int, seed: int = 3) -> Grasps:
    """Chords near the centre of mass along about the shortest axis (x), ray cast on the mesh."""
    import trimesh

    rng = np.random.default_rng(np.random.SeedSequence(seed))
    mesh = trimesh.Trimesh(obj.vertices, obj.faces)
    g = _unit(np.array([1.0, 0.0, 0.0]) + rng.normal(scale=0.1, size=(n, 3)))
    c = mesh.center_mass + rng.normal(scale=0.004, size=(n, 3))
    far = c + 0.2 * g
    loc, ray, _ = mesh.ray.intersects_location(far, -g, multiple_hits=False)
    p2 = np.full((n, 3), np.nan)
    p2[ray] = loc
    loc, ray, _ = mesh.ray.intersects_location(c - 0.2 * g, g, multiple_hits=False)
    p1 = np.full((n, 3), np.nan)
    p1[ray] = loc
    keep = np.isfinite(p1).all(1) & np.isfinite(p2).all(1)
    p1, p2 = p1[keep], p2[keep]
    # approach near ±y (the 3 cm semi-axis): the palm, 37.5 mm behind e, then clears the object
    g = _unit(p2 - p1)
    a = np.where(rng.random((len(g), 1)) < 0.5, -1.0, 1.0) * [[0.0, 1.0, 0.0]]
    a = a + rng.normal(scale=0.15, size=a.shape)
    a = _unit(a - (a * g).sum(1, keepdims=True) * g)
    return p1, p2, a


def _primitive_set(n: int, seed: int = 5) -> list[tuple[str, ObjectSpec, Grasps]]:
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    cube = np.array([0.04, 0.04, 0.04])
    return [
        (
            "cube 4 cm",
            ObjectSpec.from_primitive({"type": "box", "size": cube.tolist()}),
            _box_positives(cube, rng, n),
        ),
        (
            "cylinder 4x10 cm",
            ObjectSpec.from_primitive({"type": "cylinder", "radius": 0.02, "height": 0.1}),
            _cylinder_grasps(0.02, 0.1, rng, n),
        ),
        (
            "sphere 4 cm",
            ObjectSpec.from_primitive({"type": "sphere", "radius": 0.02}),
            _sphere_grasps(0.02, rng, n),
        ),
    ]


def _time(
    obj: ObjectSpec,
    grasps: Grasps,
    threads: int,
    profile: PhysicsProfile | None,
    protocol: TrialProtocol | None,
) -> tuple[float, dict[str, np.ndarray]]:
    t0 = time.perf_counter()
    r = run_trials(obj, grasps, profile, protocol, threads=threads)
    return time.perf_counter() - t0, r


def _time_workers(
    obj: ObjectSpec,
    grasps: Grasps,
    workers: int,
    profile: PhysicsProfile | None,
    protocol: TrialProtocol | None,
) -> tuple[float, dict[str, np.ndarray]]:
    """Wall time of the trials split evenly over `workers` joblib loky processes (how
    `datagen run --jobs N` runs the validate stage), their results joined in order."""
    from joblib import Parallel, delayed

    parts = np.array_split(np.arange(len(grasps[0])), workers)
    jobs = [delayed(run_trials)(obj, tuple(g[p] for g in grasps), profile, protocol) for p in parts]
    t0 = time.perf_counter()
    results = Parallel(n_jobs=workers, backend="loky")(jobs)
    elapsed = time.perf_counter() - t0
    return elapsed, {k: np.concatenate([r[k] for r in results]) for k in results[0]}


def _warm_workers(workers: int, obj: ObjectSpec, grasps: Grasps, profile: Any, protocol: Any) -> None:
    """Start the loky processes and load the gripper in each (once-per-process costs)."""
    from joblib import Parallel, delayed

    one = tuple(g[:1] for g in grasps)
    Parallel(n_jobs=workers, backend="loky")(
        delayed(run_trials)(obj, one, profile, protocol) for _ in range(workers)
    )


def run_benchmark(
    n_trials: int = 96,
    profile: PhysicsProfile | None = None,
    protocol: TrialProtocol | None = None,
    repeat: int = 1,
) -> dict[str, Any]:
    """Trials/s on 1 worker (= per core) for primitives and a 30-part mesh, and the speed-up of
    2 workers (loky processes, as the validate stage runs under ``--jobs 2``) and of 2 rollout
    threads in one process (`run_trials(threads=2)`), over 1.

    Every trial set is a set of analytic positives, so nearly all run the whole protocol (the
    expensive case; rejected or empty-handed trials stop early). Times include model building,
    the pregrasp check and the result post-processing, not the once-per-process costs (starting
    workers, loading the gripper and hulling its meshes): warm-up trials run first. `repeat` > 1
    keeps the best time.
    """
    sets = [(name, obj, g) for name, obj, g in _primitive_set(n_trials)]
    mesh = mesh_object(30)
    sets.append(("mesh 30 parts", mesh, _mesh_grasps(mesh, n_trials)))
    out: dict[str, Any] = {"cpu_count": os.cpu_count(), "sets": []}
    name, obj, grasps = sets[0]
    run_trials(obj, tuple(g[:1] for g in grasps), profile, protocol)
    _warm_workers(2, obj, grasps, profile, protocol)
    for name, obj, grasps in sets:
        row: dict[str, Any] = {"name": name, "trials": len(grasps[0])}
        results = {}
        for label, timer, n in (
            ("1", _time, 1),
            ("workers_2", _time_workers, 2),
            ("threads_2", _time, 2),
        ):
            best = math.inf
            for _ in range(repeat):
                t, r = timer(obj, grasps, n, profile, protocol)
                best = min(best, t)
            row[f"seconds_{label}"] = best
            row[f"trials_per_s_{label}"] = len(grasps[0]) / best
            results[label] = r
        ran = ~results["1"]["pregrasp_collision"]
        full = np.isfinite(results["1"]["shaking_linear"])
        row["simulated"] = int(ran.sum())
        row["full_protocol"] = int(full.sum())
        row["success"] = int(results["1"]["success"].sum())
        row["per_core"] = row["trials_per_s_1"]
        for label in ("workers_2", "threads_2"):
            row[f"speedup_{label}"] = row["seconds_1"] / row[f"seconds_{label}"]
        row["same_results"] = all(
            np.array_equal(results["1"][k], results[label][k], equal_nan=True)
            for label in ("workers_2", "threads_2")
            for k in results["1"]
        )
        out["sets"].append(row)
    prim = [r for r in out["sets"] if not r["name"].startswith("mesh")]
    out["primitive_per_core"] = sum(r["trials"] for r in prim) / sum(r["seconds_1"] for r in prim)
    for label in ("workers_2", "threads_2"):
        out[f"primitive_speedup_{label}"] = sum(r["seconds_1"] for r in prim) / sum(
            r[f"seconds_{label}"] for r in prim
        )
        out[f"mesh_speedup_{label}"] = out["sets"][-1][f"speedup_{label}"]
    out["mesh_per_core"] = out["sets"][-1]["per_core"]
    return out


def format_benchmark(d: dict[str, Any]) -> str:
    """A table of the benchmark: trials, full-protocol trials, trials/s on 1 worker, 2 worker
    processes and 2 rollout threads, and the speed-ups."""
    lines = [
        f"validate benchmark ({d['cpu_count']} CPUs; targets: ≥ 40 trials/s/core primitives, ≥ 10 for "
        "30-part meshes, ≥ 1.8× on 2 workers)",
        "| set | trials | full protocol | success | trials/s 1 worker | 2 workers | speed-up "
        "| 2 rollout threads | speed-up | same results |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in d["sets"]:
        lines.append(
            f"| {r['name']} | {r['trials']} | {r['full_protocol']} | {r['success']} | "
            f"{r['trials_per_s_1']:.1f} | {r['trials_per_s_workers_2']:.1f} | "
            f"{r['speedup_workers_2']:.2f}× | "
            f"{r['trials_per_s_threads_2']:.1f} | {r['speedup_threads_2']:.2f}× | {r['same_results']} |"
        )
    lines.append(
        f"primitives: {d['primitive_per_core']:.1f} trials/s/core, "
        f"{d['primitive_speedup_workers_2']:.2f}× on 2 workers ({d['primitive_speedup_threads_2']:.2f}× "
        f"on 2 threads); 30-part mesh: {d['mesh_per_core']:.1f} trials/s/core, "
        f"{d['mesh_speedup_workers_2']:.2f}× ({d['mesh_speedup_threads_2']:.2f}×)"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    what = argv[0] if argv else "bench"
    if what == "bench":
        print(format_benchmark(run_benchmark()))
    elif what == "calibrate":
        print(format_calibration(run_calibration(verbose=True)))
    else:
        print("usage: python -m datagen.bench_validate [bench|calibrate]", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
