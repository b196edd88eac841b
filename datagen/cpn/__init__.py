"""The contact point network (CPN, paper §3.3) on `samples` shards: model, input transform, trainer,
checkpoints and the inference scorer.

Needs PyTorch, the `train` extra (`pip install -e ".[train]"`); importing this package does not, so
the rest of datagen works without it. `datagen.cpn.load(path)` gives a scorer of contact pairs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from datagen.errors import DatagenError


def require_torch() -> Any:
    """The `torch` module, or a DatagenError saying how to install it."""
    try:
        import torch
    except ImportError as exc:
        raise DatagenError(
            'the CPN trainer and scorer need PyTorch: pip install -e ".[train]" '
            "(the CPU build first where no CUDA is wanted: pip install torch==2.13.0)"
        ) from exc
    return torch


def load(path: str | Path, device: Any = None) -> Any:
    """A `Scorer` of contact pairs from the checkpoint at `path` (see `datagen.cpn.inference`)."""
    require_torch()
    from datagen.cpn.inference import load as load_scorer

    return load_scorer(path, device)
