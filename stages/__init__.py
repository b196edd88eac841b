"""Pipeline stages, one module each; `get_stage(name)` returns its `datagen.stage.Stage`."""

from __future__ import annotations

from importlib import import_module

from datagen.stage import Stage

# Pipeline order; a stage reads only stages before it. `evaluate` and `clutter` (clutter-removal
# rounds) run in evaluations (`datagen evaluate`), after `objects`.
STAGE_NAMES = ("objects", "analyze", "validate", "scenes", "mine", "evaluate", "clutter")


def get_stage(name: str) -> Stage:
    if name not in STAGE_NAMES:
        raise KeyError(f"unknown stage {name!r} (known: {', '.join(STAGE_NAMES)})")
    return import_module(f"datagen.stages.{name}").STAGE
