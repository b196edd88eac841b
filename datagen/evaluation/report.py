"""`datagen report EVAL_DIR [EVAL_B ...]`: the paper's Table 1 layout for one or more evaluations.

Per object set × clutter level (a cell) and evaluation: the attempts (scenes), the share that
found a grasp, and over the found grasps the mean AS (95% bootstrap interval), the share with AS ≥
the threshold, CFR and tray-exempt CFR (95% Wilson intervals). Where a cell's set is one of the
paper's (primitives, procedural, or a set named kit), the paper's CPN and VGN rows stand beside it.
Written as Markdown, JSON and a PNG (metric against clutter level, a line per set and evaluation).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from datagen.errors import DatagenError
from datagen.evaluation.manifest import is_evaluation
from datagen.record import Record
from datagen.stats import iter_attrs

__all__ = ["PAPER_TABLE1", "evaluation_summary", "wilson_interval", "bootstrap_interval", "write_report"]

BOOTSTRAP_SAMPLES = 2000
Z95 = 1.959963984540054

# Cai et al., CoRL 2022, Table 1 (AS / CFR % / GSR %): the paper's set → clutter → method.
PAPER_TABLE1: dict[str, dict[int, dict[str, tuple[float, float, float]]]] = {
    "Primitive": {
        5: {"VGN": (0.654, 47.0, 78.0), "VPN": (0.954, 93.2, 99.7), "CPN": (0.987, 98.1, 100.0)},
        10: {"VGN": (0.629, 33.4, 66.5), "VPN": (0.958, 91.5, 99.9), "CPN": (0.986, 95.9, 99.9)},
        15: {"VGN": (0.631, 28.8, 62.8), "VPN": (0.960, 90.1, 99.6), "CPN": (0.985, 96.5, 99.8)},
        20: {"VGN": (0.621, 27.2, 58.8), "VPN": (0.961, 86.4, 99.2), "CPN": (0.985, 95.4, 99.7)},
    },
    "Kit": {
        5: {"VGN": (0.638, 71.1, 82.9), "VPN": (0.917, 88.8, 94.1), "CPN": (0.970, 93.3, 98.8)},
        10: {"VGN": (0.621, 56.6, 84.0), "VPN": (0.973, 85.5, 93.8), "CPN": (0.980, 93.0, 99.3)},
        15: {"VGN": (0.614, 44.0, 80.1), "VPN": (0.952, 81.0, 95.6), "CPN": (0.980, 91.8, 99.7)},
        20: {"VGN": (0.608, 34.0, 79.1), "VPN": (0.946, 76.2, 95.0), "CPN": (0.980, 90.0, 99.4)},
    },
    "Procedural": {
        5: {"VGN": (0.424, 47.9, 71.6), "VPN": (0.801, 69.3, 92.9), "CPN": (0.945, 89.6, 98.4)},
        10: {"VGN": (0.470, 51.3, 68.1), "VPN": (0.794, 67.2, 90.7), "CPN": (0.939, 88.2, 98.6)},
        15: {"VGN": (0.483, 43.4, 63.5), "VPN": (0.796, 66.0, 90.1), "CPN": (0.940, 88.6, 98.7)},
        20: {"VGN": (0.471, 38.6, 65.9), "VPN": (0.785, 62.9, 89.4), "CPN": (0.942, 90.3, 98.1)},
    },
}
PAPER_METHODS = ("CPN", "VGN")


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a rate (95% for the default z); (nan, nan) for n = 0."""
    if n == 0:
        return math.nan, math.nan
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def bootstrap_interval(
    values: np.ndarray, seed: int = 0, samples: int = BOOTSTRAP_SAMPLES
) -> tuple[float, float]:
    """95% percentile bootstrap interval of the mean of `values` (deterministic for a seed)."""
    values = np.asarray(values, np.float64)
    if len(values) == 0:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    means = values[rng.integers(0, len(values), (samples, len(values)))].mean(axis=1)
    return float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def _paper_set(record: Record, name: str) -> str | None:
    """The paper's set matching object set `name`: by its built-in kind, or a set named kit."""
    spec = next((s for s in record.manifest["objects"]["sets"] if s["name"] == name), {})
    builtin = {"primitives": "Primitive", "procedural": "Procedural"}.get(spec.get("builtin", ""))
    return builtin or ("Kit" if name.lower() == "kit" else None)


def _rate(flags: list[bool]) -> dict[str, Any]:
    k, n = int(sum(flags)), len(flags)
    return {"value": k / n if n else math.nan, "ci95": list(wilson_interval(k, n)), "count": k}


def evaluation_summary(directory: Path) -> dict[str, Any]:
    """The cells of one evaluation directory: counts, metrics and intervals, mean step seconds."""
    record = Record.load(directory)
    if not is_evaluation(record.manifest):
        raise DatagenError(f"{record.path}: not an evaluation (made by `datagen evaluate`)")
    p = record.manifest["evaluate"]
    attempts = [attrs for _, attrs in iter_attrs(record, "evaluate")]
    cells = []
    for name in p["sets"]:
        for level in p["clutter"]:
            rows = [a for a in attempts if a["object_set"] == name and a["clutter"] == level]
            found = [a for a in rows if a["found"]]
            scores = np.array([a["as_score"] for a in found])
            threshold = p["metrics"]["as_threshold"]
            cells.append(
                {
                    "set": name,
                    "paper_set": _paper_set(record, name),
                    "clutter": level,
                    "scenes": len(rows),
                    "planned": p["scenes_per_cell"],
                    "found": _rate([a["found"] for a in rows]),
                    "as_mean": {
                        "value": float(scores.mean()) if len(scores) else math.nan,
                        "ci95": list(bootstrap_interval(scores, seed=len(cells))),
                    },
                    "as_share": _rate([s >= threshold for s in scores]),
                    "cfr": _rate([a["collision_free"] for a in found]),
                    "cfr_tray_exempt": _rate([a["collision_free_tray_exempt"] for a in found]),
                }
            )
    steps: dict[str, list[float]] = {}
    for a in attempts:
        for step, seconds in json.loads(a["timings"]).items():
            steps.setdefault(step, []).append(seconds)
    return {
        "name": record.manifest["dataset"]["name"],
        "directory": str(record.directory),
        "scorer": p["scorer"],
        "as_threshold": p["metrics"]["as_threshold"],
        "attempts": len(attempts),
        "failed": len(record.stage_failed("evaluate")),
        "cells": cells,
        "mean_seconds": {step: float(np.mean(v)) for step, v in sorted(steps.items())},
    }


def _label(summary: dict[str, Any], labels: list[str]) -> str:
    label = summary["scorer"]["name"]
    return label if labels.count(label) == 1 else f"{label} ({Path(summary['directory']).name})"


def _fmt(value: float, digits: int, scale: float = 1.0) -> str:
    return "–" if math.isnan(value) else f"{value * scale:.{digits}f}"


def _interval(metric: dict[str, Any], digits: int, scale: float = 1.0) -> str:
    lo, hi = metric["ci95"]
    if math.isnan(metric["value"]):
        return "–"
    return f"{_fmt(metric['value'], digits, scale)} [{_fmt(lo, digits, scale)}, {_fmt(hi, digits, scale)}]"


def markdown(summaries: list[dict[str, Any]]) -> str:
    """The report as Markdown: the Table-1 layout (AS / CFR), then each evaluation's details."""
    names = [s["scorer"]["name"] for s in summaries]
    labels = [_label(s, names) for s in summaries]
    keys = list(
        dict.fromkeys((c["set"], c["clutter"], c["paper_set"]) for s in summaries for c in s["cells"])
    )
    by_key = [{(c["set"], c["clutter"]): c for c in s["cells"]} for s in summaries]
    paper = any(k[2] for k in keys)
    head = ["set", "#"] + [f"{label} AS / CFR / CFR tray exempt (found)" for label in labels]
    head += [f"paper {m} AS / CFR tray exempt" for m in PAPER_METHODS] if paper else []
    lines = [
        "## AS / CFR (Table 1 layout)",
        "",
        "AS: mean antipodal score of the found grasps at the true surfaces; CFR: % of found grasps "
        "touching no object, tray or ground; tray exempt: touching no object (the authors' rule, "
        "comparable to the paper's CFR); found: scenes with a grasp / scenes. Paper rows: Cai et "
        "al., CoRL 2022, Table 1.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for name, level, paper_set in keys:
        row = [name, str(level)]
        for cells in by_key:
            c = cells.get((name, level))
            if c is None:
                row.append("–")
                continue
            rates = f"{_fmt(c['cfr']['value'], 1, 100)} / {_fmt(c['cfr_tray_exempt']['value'], 1, 100)}"
            row.append(f"{_fmt(c['as_mean']['value'], 3)} / {rates} ({c['found']['count']}/{c['scenes']})")
        if paper:
            for method in PAPER_METHODS:
                ref = PAPER_TABLE1.get(paper_set or "", {}).get(level, {}).get(method)
                row.append("–" if ref is None else f"{ref[0]:.3f} / {ref[1]:.1f}")
        lines.append("| " + " | ".join(row) + " |")
    for summary, label in zip(summaries, labels, strict=True):
        threshold = summary["as_threshold"]
        lines += [
            "",
            f"## {label}: {summary['name']} ({summary['directory']})",
            "",
            f"scorer: `{json.dumps(summary['scorer'], sort_keys=True)}`; {summary['attempts']} attempts, "
            f"{summary['failed']} failed. Found: % of scenes with a grasp; the rest over found grasps, "
            "95% intervals (bootstrap for AS, Wilson for rates).",
            "",
            f"| set | # | scenes | found % | AS mean | AS ≥ {threshold:g} % | CFR % | CFR tray exempt % |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for c in summary["cells"]:
            metrics = [
                _interval(c["found"], 1, 100),
                _interval(c["as_mean"], 3),
                _interval(c["as_share"], 1, 100),
            ]
            metrics += [_interval(c["cfr"], 1, 100), _interval(c["cfr_tray_exempt"], 1, 100)]
            lines.append(
                f"| {c['set']} | {c['clutter']} | {c['scenes']}/{c['planned']} | "
                + " | ".join(metrics)
                + " |"
            )
        seconds = summary["mean_seconds"]
        if seconds:
            lines += [
                "",
                "mean seconds per attempt: " + ", ".join(f"{k} {v:.3f}" for k, v in seconds.items()),
            ]
    return "\n".join(lines) + "\n"


_PANELS = (
    ("as_mean", "AS mean", 1.0),
    ("as_share", "AS ≥ threshold (%)", 100.0),
    ("cfr", "CFR (%)", 100.0),
    ("cfr_tray_exempt", "CFR, tray exempt (%)", 100.0),
)


def plot(summaries: list[dict[str, Any]], path: Path) -> Path:
    """PNG of each metric against clutter level: a line per object set and evaluation, 95% bars."""
    names = [s["scorer"]["name"] for s in summaries]
    fig = Figure(figsize=(11, 8))
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 2).ravel()
    for ax, (metric, title, scale) in zip(axes, _PANELS, strict=True):
        for summary in summaries:
            label = _label(summary, names)
            for name in dict.fromkeys(c["set"] for c in summary["cells"]):
                cells = [c for c in summary["cells"] if c["set"] == name]
                x = np.array([c["clutter"] for c in cells], float)
                y = np.array([c[metric]["value"] for c in cells]) * scale
                lo, hi = (np.array([c[metric]["ci95"][i] for c in cells]) * scale for i in (0, 1))
                ax.errorbar(x, y, yerr=[y - lo, hi - y], marker="o", capsize=3, label=f"{label}: {name}")
        ax.set_title(title)
        ax.set_xlabel("objects in the tray")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


def _nan_to_none(value: Any) -> Any:
    """JSON has no NaN: undefined values (an empty cell's rates) become null."""
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: _nan_to_none(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_nan_to_none(v) for v in value]
    return value


def write_report(directories: list[Path], out: Path) -> tuple[str, list[Path]]:
    """Write report.md, report.json and report.png of the evaluations into `out`; return the
    Markdown and the paths."""
    summaries = [evaluation_summary(Path(d)) for d in directories]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    text = markdown(summaries)
    (out / "report.md").write_text(text)
    data = json.dumps(_nan_to_none({"evaluations": summaries}), indent=1, sort_keys=True, allow_nan=False)
    (out / "report.json").write_text(data + "\n")
    png = plot(summaries, out / "report.png")
    return text, [out / "report.md", out / "report.json", png]
