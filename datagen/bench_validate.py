"""Throughput benchmark and physics calibration of the grasp trials (`datagen.trials`).

- `run_benchmark()` / `format_benchmark()`: trials per second per core on primitives and on a
  30-part convex decomposition, and the speed-up of 2 worker processes (and of 2 rollout
  threads) over 1.
- `run_calibration()` / `format_calibration()`: both verdicts (in hand, at contacts) of analytic
  positives, analytic negatives and friction-limited (Coulomb) cases on primitives of the paper's
  sizes, of the pad-offset pinch next to the reference figures (`PAD_OFFSET_REFERENCE`), and of
  the grasp analysis' positives on household meshes (the mug with its handle, the duck, built by
  the objects stage) under cone × impratio × noslip × timestep, pad rim variants and the
  decomposition; the table behind `PhysicsProfile`'s defaults.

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

import mujoco
import numpy as np

from datagen.physics import ObjectSpec, PhysicsProfile
from datagen.trials import TrialProtocol, run_trials

__all__ = [
    "PAD_OFFSET_REFERENCE",
    "CalibrationCase",
    "calibration_cases",
    "calibration_configs",
    "format_benchmark",
    "format_calibration",
    "household_cases",
    "household_object",
    "mesh_object",
    "pad_offset_cases",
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
    """Trials of one object and the outcome physics should give. `kind`:

    - positive: held (in hand and at contacts); negative: not held at the tried contacts (the
      in-hand verdict is reported: an edge grasp may turn until a face lies flat, then hold);
      coulomb: `expected` under both rules;
    - offset: the pad-offset pinch, `offsets` (m) per trial, scored against the reference;
    - household: the grasp analysis' positives on a mesh object, reported (no expectation).
    """

    name: str
    kind: str
    obj: ObjectSpec
    grasps: Grasps
    expected: bool | None = None
    offsets: np.ndarray | None = None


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


def calibration_cases(n: int = 8, seed: int = 2022, household: bool = True) -> list[CalibrationCase]:
    """Primitives of the paper's sizes (§6.1) with the outcome rigid-body Coulomb physics gives,
    the pad-offset pinch (`pad_offset_case`) and, if `household`, `household_cases`.

    - positive: opposite-face grasps of boxes (cubes 2 and 3 cm, box 3×7.5×12 cm, thin strip
      1×1×8 cm), chords through the centre of spheres (Ø 3, 5.9 cm), side grasps through the axis
      of cylinders (Ø 4 cm, thin Ø 1 cm), and the grasp analysis' own positives on ellipsoids of
      3×3.3×3.6 and 4×6×8 cm (off-centre chords within the 15° cones): must hold.
    - negative: analytic negatives across edges (adjacent box faces, cylinder cap-to-side, score
      ≤ 0.5): must not hold at the tried contacts (the pads squeeze them out or turn them).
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
    cases.extend(pad_offset_cases())
    if household:
        cases.extend(household_cases(rng=rng))
    return cases


#: Held fraction of the independent reference (particle-based soft-contact simulator, Panda
#: grasps on household meshes) by the contact line's offset from the pad centre, mm.
PAD_OFFSET_REFERENCE = (((0, 3), 1.00), ((3, 6), 0.89), ((6, 9), 0.44), ((9, 12), 0.09), ((12, 15), 0.0))


def _offset_pinch(r: float, h: float, offset: np.ndarray, along: str) -> Grasps:
    """Pinches of a cylinder (radius r, height h, axis z) whose contact line lies `offset` [M] (m)
    off the pad centre: towards the fingertip (``"tip"``: axis across the approach, through e's
    plane) or along the finger's side (``"+x"``/``"-x"``: axis along the approach, e 15 mm below
    the top cap). Flat pads would touch the cylinder along the line nearest them; past the pad's
    outline they touch it at their rim instead."""
    n = len(offset)
    half = np.sqrt(r * r - offset**2)
    p1 = np.stack([-half, offset, np.zeros(n)], 1)
    if along == "tip":
        a = np.tile([0.0, -1.0, 0.0], (n, 1))
    else:
        p1[:, 1] *= 1.0 if along == "+x" else -1.0
        p1[:, 2] = h / 2 - 0.015
        a = np.tile([0.0, 0.0, -1.0], (n, 1))
    p2 = p1 * [-1.0, 1.0, 1.0]
    return p1, p2, a


def pad_offset_cases(
    radii: tuple[float, ...] = (0.015, 0.02, 0.03), step: float = 0.0015, reach: float = 0.015
) -> list[CalibrationCase]:
    """The pad-offset pinch: cylinders Ø 30, 40, 60 × 100 mm pinched with the contact line 0,
    1.5, ..., 13.5 mm off the pad centre, towards the fingertip and to either side."""
    offsets = np.arange(0.0, reach - 1e-9, step)
    cases = []
    for r in radii:
        obj = ObjectSpec.from_primitive({"type": "cylinder", "radius": r, "height": 0.1})
        for along in ("tip", "+x", "-x"):
            name = f"cyl{2000 * r:.0f} offset {along}"
            cases.append(
                CalibrationCase(name, "offset", obj, _offset_pinch(r, 0.1, offsets, along), None, offsets)
            )
    return cases


HOUSEHOLD_CALIBRATION = ("mug", "duck")


def household_object(object_id: str, decomposition: str = "coacd") -> tuple[ObjectSpec, dict]:
    """A household object built by the objects stage with its manifest defaults (and
    `decomposition`): its `ObjectSpec` and shard item."""
    import tempfile
    from pathlib import Path

    from datagen.bench import _object_params
    from datagen.objectsets import build_object, enumerate_set

    source = next(
        s
        for s in enumerate_set({"name": "h", "builtin": "household"}, Path.cwd())
        if s.object_id == object_id
    )
    with tempfile.TemporaryDirectory() as tmp:
        item = build_object(
            source, work_dir=Path(tmp), **{**_object_params(), "decomposition": decomposition}
        )
    return ObjectSpec.from_item(item, name=object_id), item


def household_cases(
    n: int = 24, rng: np.random.Generator | None = None, decomposition: str = "coacd"
) -> list[CalibrationCase]:
    """`n` of the grasp analysis' positives (3 mm mesh, the Panda) on each of
    `HOUSEHOLD_CALIBRATION`, each at one of its free approaches, on the object as the objects
    stage builds it."""
    from datagen.antipodal import analyze_mesh
    from datagen.approach import approach_vector
    from datagen.gripper import load_gripper

    rng = rng or np.random.default_rng(np.random.SeedSequence(2022))
    cases = []
    for object_id in HOUSEHOLD_CALIBRATION:
        obj, item = household_object(object_id, decomposition)
        d = item["datasets"]
        res = analyze_mesh(d["vertices"], d["faces"], d["vertex_normals"], load_gripper("panda"))
        pos = rng.choice(np.flatnonzero(res["label"]), n, replace=False)
        k = np.array([rng.choice(np.flatnonzero(res["free"][i])) for i in pos])
        p1, p2 = res["p1"][pos].astype(np.float64), res["p2"][pos].astype(np.float64)
        a = approach_vector(p2 - p1, res["approach0"][pos], k, res["free"].shape[1])
        label = f"{object_id} ({item['attrs']['num_parts']} {decomposition} parts)"
        cases.append(CalibrationCase(label, "household", obj, (p1, p2, a)))
    return cases


Config = tuple[str, PhysicsProfile, str]  # name, profile, decomposition of the household objects


def calibration_configs() -> list[Config]:
    """cone × impratio × noslip × timestep around the `PhysicsProfile` defaults; then, at the
    default solver, the pads (box pads; rim radius × rim friction) and V-HACD's parts for the
    household objects."""
    base = PhysicsProfile()
    out = []
    for cone, imp, noslip, dt in itertools.product(
        ("pyramidal", "elliptic"), (1.0, 10.0, 30.0), (0, 10), (0.001, 0.002, 0.003, 0.004)
    ):
        p = replace(base, cone=cone, impratio=imp, noslip_iterations=noslip, timestep=dt)
        out.append((f"{cone[:4]} imp{imp:g} noslip{noslip} dt{dt * 1e3:g}ms", p, "coacd"))
    out.append(("box pads (rim 0)", replace(base, pad_rim_radius=0.0), "coacd"))
    for radius, friction in itertools.product((0.002, 0.003, 0.0035, 0.004), (0.1, 0.15, 0.25, 1.0)):
        p = replace(base, pad_rim_radius=radius, pad_rim_friction=friction)
        out.append((f"rim {radius * 1e3:g} mm x{friction:g}", p, "coacd"))
    out.append(("default, V-HACD parts", base, "vhacd"))
    return out


def _rate(hits: float, total: float) -> float:
    return hits / total if total else float("nan")


def run_calibration(
    configs: list[Config] | None = None,
    cases: list[CalibrationCase] | None = None,
    protocol: TrialProtocol | None = None,
    verbose: bool = False,
) -> dict[str, Any]:
    """Both verdicts per config and case kind: {"configs": [{name, profile, ...}], "cases": [...]}.

    Rates are over simulated trials (pregrasp collisions excluded, counted apart). Household
    cases are rebuilt with the decomposition a config names (`household_cases`).
    """
    configs = configs or calibration_configs()
    cases = cases or calibration_cases()
    by_decomposition = {"coacd": [c for c in cases if c.kind == "household"]}
    rows = []
    for name, prof, decomposition in configs:
        if decomposition not in by_decomposition:
            by_decomposition[decomposition] = household_cases(decomposition=decomposition)
        run = [c for c in cases if c.kind != "household"] + by_decomposition[decomposition]
        wall, cpu = time.perf_counter(), time.process_time()
        count = {
            k: np.zeros(3) for k in ("positive", "negative", "coulomb", "household")
        }  # in hand, at contacts, n
        offset_held, offset_n = np.zeros(len(PAD_OFFSET_REFERENCE)), np.zeros(len(PAD_OFFSET_REFERENCE))
        creep: list[float] = []
        pen: list[float] = []
        closing: list[float] = []
        per_case = {}
        n_pregrasp = household_pregrasp = trials = 0
        for case in run:
            r = run_trials(case.obj, case.grasps, prof, protocol)
            ran = ~r["pregrasp_collision"]
            trials += len(ran)
            n_pregrasp += int((~ran).sum())
            per_case[case.name] = (int(r["in_hand"][ran].sum()), int(ran.sum()))
            if case.kind == "offset":
                bins = np.searchsorted(
                    [hi for (_, hi), _ in PAD_OFFSET_REFERENCE], case.offsets * 1e3, side="right"
                )
                np.add.at(offset_held, bins[ran], r["in_hand"][ran])
                np.add.at(offset_n, bins[ran], 1)
                continue
            if case.kind == "coulomb":
                count["coulomb"] += [
                    (r["in_hand"][ran] == case.expected).sum(),
                    (r["at_contacts"][ran] == case.expected).sum(),
                    ran.sum(),
                ]
                continue
            count[case.kind] += [r["in_hand"][ran].sum(), r["at_contacts"][ran].sum(), ran.sum()]
            if case.kind == "household":
                household_pregrasp += int((~ran).sum())
                closing.extend(r["closing_angular"][r["in_hand"]].tolist())
            if case.kind == "positive":
                creep.extend(r["shaking_linear"][r["in_hand"]].tolist())
                pen.extend(r["penetration"][np.isfinite(r["penetration"])].tolist())
        row = {
            "name": name,
            "decomposition": decomposition,
            "profile": prof.as_dict(),
            "seconds": time.perf_counter() - wall,
            "cpu_seconds": time.process_time() - cpu,
            "trials": trials,
            "pregrasp": n_pregrasp,
            "cases": per_case,
            "offset_held": (offset_held / np.maximum(offset_n, 1)).tolist(),
            "household_pregrasp": _rate(household_pregrasp, household_pregrasp + count["household"][2]),
            "household_closing_deg": float(np.degrees(np.median(closing))) if closing else float("nan"),
        }
        for kind, (in_hand, at_contacts, n) in count.items():
            row[f"{kind}_in_hand"] = _rate(in_hand, n)
            row[f"{kind}_at_contacts"] = _rate(at_contacts, n)
        reference = np.array([held for _, held in PAD_OFFSET_REFERENCE])
        row["offset_error"] = float(np.abs(np.asarray(row["offset_held"]) - reference).mean())
        row["creep_mm"] = 1e3 * float(np.median(creep)) if creep else float("nan")
        row["creep_max_mm"] = 1e3 * float(np.max(creep)) if creep else float("nan")
        row["penetration_max_mm"] = 1e3 * float(np.max(pen)) if pen else float("nan")
        rows.append(row)
        if verbose:
            print(_calib_line(row), flush=True)
    names = [(c.name, c.kind, len(c.grasps[0])) for c in cases]
    return {"configs": rows, "cases": names}


def _calib_line(r: dict[str, Any]) -> str:
    offsets = " / ".join(f"{x:.0%}" for x in r["offset_held"])
    return (
        f"| {r['name']:<26} | {r['positive_in_hand']:5.0%} | {r['positive_at_contacts']:5.0%} | "
        f"{r['negative_at_contacts']:5.0%} | {r['negative_in_hand']:5.0%} | {r['coulomb_in_hand']:5.0%} | "
        f"{offsets} | {r['offset_error']:.2f} | {r['household_in_hand']:5.0%} | "
        f"{r['household_at_contacts']:5.0%} | {r['household_pregrasp']:4.0%} | "
        f"{r['household_closing_deg']:4.1f} | {r['creep_mm']:4.2f} / {r['creep_max_mm']:5.2f} | "
        f"{r['penetration_max_mm']:4.2f} | {r['trials'] / r['cpu_seconds']:5.1f} |"
    )


def format_calibration(d: dict[str, Any]) -> str:
    """Markdown tables: per config, then in-hand successes per case."""
    bins = " / ".join(f"{lo}-{hi}" for (lo, hi), _ in PAD_OFFSET_REFERENCE)
    reference = " / ".join(f"{held:.0%}" for _, held in PAD_OFFSET_REFERENCE)
    head = (
        "| config | positives in hand | positives at contacts | negatives at contacts | negatives in hand "
        f"| coulomb right | pad offset {bins} mm held (reference {reference}) | offset error "
        "| household in hand | household at contacts | household pregrasp | household closing rotation, "
        "median (°) | slip of held positives, median / max (mm) | max pad penetration, positives (mm) "
        "| trials / CPU s |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    )
    lines = [head] + [_calib_line(r) for r in d["configs"]]
    names = [c[0] for c in d["cases"]]
    lines += [
        "",
        "In hand / simulated trials per case (pregrasp collisions left out):",
        "",
        "| config | " + " | ".join(names) + " |",
        "|---" * (len(names) + 1) + "|",
    ]
    for r in d["configs"]:
        cells = [f"{r['cases'][n][0]}/{r['cases'][n][1]}" if n in r["cases"] else "" for n in names]
        lines.append(f"| {r['name']} | " + " | ".join(cells) + " |")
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
) -> tuple[float, float, dict[str, np.ndarray]]:
    """(wall s, CPU s of this process, results) of `run_trials`."""
    t0, c0 = time.perf_counter(), time.process_time()
    r = run_trials(obj, grasps, profile, protocol, threads=threads)
    return time.perf_counter() - t0, time.process_time() - c0, r


def _time_workers(
    obj: ObjectSpec,
    grasps: Grasps,
    workers: int,
    profile: PhysicsProfile | None,
    protocol: TrialProtocol | None,
) -> tuple[float, float, dict[str, np.ndarray]]:
    """Wall time of the trials split evenly over `workers` joblib loky processes (how
    `datagen run --jobs N` runs the validate stage), their results joined in order (CPU: NaN)."""
    from joblib import Parallel, delayed

    parts = np.array_split(np.arange(len(grasps[0])), workers)
    jobs = [delayed(run_trials)(obj, tuple(g[p] for g in grasps), profile, protocol) for p in parts]
    t0 = time.perf_counter()
    results = Parallel(n_jobs=workers, backend="loky")(jobs)
    elapsed = time.perf_counter() - t0
    return elapsed, math.nan, {k: np.concatenate([r[k] for r in results]) for k in results[0]}


def _warm_workers(workers: int, obj: ObjectSpec, grasps: Grasps, profile: Any, protocol: Any) -> None:
    """Start the loky processes and load the gripper in each (once-per-process costs)."""
    from joblib import Parallel, delayed

    one = tuple(g[:1] for g in grasps)
    Parallel(n_jobs=workers, backend="loky")(
        delayed(run_trials)(obj, one, profile, protocol) for _ in range(workers)
    )


def _raw_rollout(obj: ObjectSpec, grasps: Grasps, profile: PhysicsProfile | None, n: int = 8) -> float:
    """CPU µs per MuJoCo step of the library call underneath: `mujoco.rollout` of `n` trials' whole
    schedule (closing then loads and shake, no early stop), nothing else."""
    from mujoco import rollout

    from datagen.gripper import grasp_frame
    from datagen.physics import build_model
    from datagen.trials import _initial_states, _schedules

    tm = build_model(obj, None, profile, check_model=False)
    p1, p2, a = (g[:n] for g in grasps)
    x0 = _initial_states(tm, grasp_frame(p1, p2, a), tm.hand.opening(np.linalg.norm(p2 - p1, axis=1)))
    u_a, u_b, _ = _schedules(tm, TrialProtocol())
    u = np.concatenate([u_a, u_b])
    data = [mujoco.MjData(tm.model)]
    controls = np.broadcast_to(u, (len(x0), *u.shape)).copy()
    c0 = time.process_time()
    rollout.rollout([tm.model], data, x0, controls, control_spec=tm.control_spec)
    return 1e6 * (time.process_time() - c0) / (len(x0) * len(u))


def _part_count_sets(n: int) -> list[tuple[str, ObjectSpec, Grasps]]:
    """Meshes of growing part counts: the ellipsoid of `mesh_object` cut into 10-120 cells, and
    the mug as the objects stage builds it (CoACD), with the analysis' positives."""
    sets = []
    for parts in (10, 60, 120):
        obj = mesh_object(parts)
        sets.append((f"mesh {parts} parts", obj, _mesh_grasps(obj, n)))
    (mug,) = [c for c in household_cases(n) if c.name.startswith("mug")]
    sets.append((mug.name, mug.obj, mug.grasps))
    return sets


def run_benchmark(
    n_trials: int = 96,
    profile: PhysicsProfile | None = None,
    protocol: TrialProtocol | None = None,
    repeat: int = 1,
) -> dict[str, Any]:
    """Trials/s on 1 worker (= per core; wall and CPU time of the process) for primitives and a
    30-part mesh, the speed-up of 2 workers (loky processes, as the validate stage runs under
    ``--jobs 2``) and of 2 rollout threads in one process (`run_trials(threads=2)`) over 1, the
    raw MuJoCo cost per step (`_raw_rollout`); then 1-worker rates on meshes of 10-120 parts and
    on the CoACD mug (what part counts cost).

    Every trial set is a set of analytic positives, so nearly all run the whole protocol (the
    expensive case; rejected or empty-handed trials stop early). Times include model building,
    the pregrasp check and the result post-processing, not the once-per-process costs (starting
    workers, loading the gripper and hulling its meshes): warm-up trials run first. `repeat` > 1
    keeps the best time.
    """
    sets = [(name, obj, g) for name, obj, g in _primitive_set(n_trials)]
    mesh = mesh_object(30)
    sets.append(("mesh 30 parts", mesh, _mesh_grasps(mesh, n_trials)))
    out: dict[str, Any] = {"cpu_count": os.cpu_count(), "sets": [], "part_counts": []}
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
            best, best_cpu = math.inf, math.inf
            for _ in range(repeat):
                t, cpu, r = timer(obj, grasps, n, profile, protocol)
                best, best_cpu = min(best, t), min(best_cpu, cpu)
            row[f"seconds_{label}"] = best
            row[f"trials_per_s_{label}"] = len(grasps[0]) / best
            results[label] = r
            if label == "1":
                row["cpu_seconds"] = best_cpu
        ran = ~results["1"]["pregrasp_collision"]
        full = np.isfinite(results["1"]["shaking_linear"])
        row["simulated"] = int(ran.sum())
        row["full_protocol"] = int(full.sum())
        row["success"] = int(results["1"]["success"].sum())
        row["per_core"] = row["trials_per_s_1"]
        row["per_cpu_second"] = len(grasps[0]) / row["cpu_seconds"]
        row["raw_us_per_step"] = _raw_rollout(obj, grasps, profile)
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
    out["primitive_per_cpu_second"] = sum(r["trials"] for r in prim) / sum(r["cpu_seconds"] for r in prim)
    for label in ("workers_2", "threads_2"):
        out[f"primitive_speedup_{label}"] = sum(r["seconds_1"] for r in prim) / sum(
            r[f"seconds_{label}"] for r in prim
        )
        out[f"mesh_speedup_{label}"] = out["sets"][-1][f"speedup_{label}"]
    out["mesh_per_core"] = out["sets"][-1]["per_core"]
    out["mesh_per_cpu_second"] = out["sets"][-1]["per_cpu_second"]
    for name, obj, grasps in _part_count_sets(max(8, n_trials // 4)):
        wall, cpu, r = _time(obj, grasps, 1, profile, protocol)
        out["part_counts"].append(
            {
                "name": name,
                "parts": len(obj.parts),
                "trials": len(grasps[0]),
                "full_protocol": int(np.isfinite(r["shaking_linear"]).sum()),
                "per_core": len(grasps[0]) / wall,
                "per_cpu_second": len(grasps[0]) / cpu,
                "raw_us_per_step": _raw_rollout(obj, grasps, profile),
            }
        )
    return out


def format_benchmark(d: dict[str, Any]) -> str:
    """Tables of the benchmark: per set, trials, full-protocol trials, trials/s on 1 worker (wall
    and CPU), 2 worker processes and 2 rollout threads, the speed-ups and MuJoCo's raw µs/step;
    then the part-count sets."""
    lines = [
        f"validate benchmark ({d['cpu_count']} CPUs; targets: ≥ 40 trials/s/core primitives, ≥ 10 for "
        "30-part meshes, ≥ 1.8× on 2 workers)",
        "| set | trials | full protocol | success | trials/s 1 worker | trials / CPU s | 2 workers "
        "| speed-up | 2 rollout threads | speed-up | same results | raw MuJoCo µs/step |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in d["sets"]:
        lines.append(
            f"| {r['name']} | {r['trials']} | {r['full_protocol']} | {r['success']} | "
            f"{r['trials_per_s_1']:.1f} | {r['per_cpu_second']:.1f} | {r['trials_per_s_workers_2']:.1f} | "
            f"{r['speedup_workers_2']:.2f}× | "
            f"{r['trials_per_s_threads_2']:.1f} | {r['speedup_threads_2']:.2f}× | {r['same_results']} | "
            f"{r['raw_us_per_step']:.1f} |"
        )
    lines.append(
        f"primitives: {d['primitive_per_core']:.1f} trials/s/core "
        f"({d['primitive_per_cpu_second']:.1f} per CPU s), "
        f"{d['primitive_speedup_workers_2']:.2f}× on 2 workers ({d['primitive_speedup_threads_2']:.2f}× "
        f"on 2 threads); 30-part mesh: {d['mesh_per_core']:.1f} trials/s/core "
        f"({d['mesh_per_cpu_second']:.1f} per CPU s), "
        f"{d['mesh_speedup_workers_2']:.2f}× ({d['mesh_speedup_threads_2']:.2f}×)"
    )
    lines += [
        "",
        "| part count | parts | trials | full protocol | trials/s 1 worker | trials / CPU s "
        "| raw MuJoCo µs/step |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in d["part_counts"]:
        lines.append(
            f"| {r['name']} | {r['parts']} | {r['trials']} | {r['full_protocol']} | {r['per_core']:.1f} | "
            f"{r['per_cpu_second']:.1f} | {r['raw_us_per_step']:.1f} |"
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
