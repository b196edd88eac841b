"""Scoring contact pairs with a trained CPN: `datagen.cpn.load(path)` → `Scorer`.

>>> scorer = datagen.cpn.load("runs/quickstart/best.pt")
>>> probability = scorer.score(sample["tsdf"], sample["p1_voxel"], sample["p2_voxel"], observed)

The volume's features are computed once; the pairs go through the head in chunks, so any number
of pairs fits in bounded memory. The checkpoint's input transform is applied as in training.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from datagen.cpn.checkpoint import load_checkpoint
from datagen.cpn.model import CPN
from datagen.cpn.transform import InputTransform


def select_device(device: Any = None) -> torch.device:
    """`None` or "auto": CUDA when present, else CPU; otherwise torch.device(device)."""
    if device is None or device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' asked for but torch sees no CUDA device")
    return device


@torch.no_grad()
def volume_logits(
    model: CPN,
    volume: torch.Tensor,
    p1: torch.Tensor,
    p2: torch.Tensor,
    chunk: int = 65536,
    autocast: bool = False,
) -> torch.Tensor:
    """Logits [N] of pairs (p1, p2) [N,3] (voxel coordinates) on one transformed volume [1,1,X,Y,Z]."""
    size = torch.tensor(volume.shape[2:], dtype=torch.float32, device=volume.device)
    with torch.autocast(volume.device.type, dtype=torch.bfloat16, enabled=autocast):
        levels = model.finish(model.features(volume), 2 * len(p1))
        out = [
            model.pair_logits(levels, p1[None, i : i + chunk], p2[None, i : i + chunk], size)[0].float()
            for i in range(0, len(p1), chunk)
        ]
    return torch.cat(out) if out else torch.zeros(0, device=volume.device)


class Scorer:
    """Grasp-quality probabilities of contact pairs on TSDF volumes, from a trained CPN."""

    def __init__(self, model: CPN, transform: InputTransform, device: torch.device, chunk: int = 65536):
        self.model = model.to(device).eval()
        self.transform = transform
        self.device = device
        self.chunk = chunk

    def score(
        self,
        tsdf: np.ndarray,
        p1_voxel: np.ndarray,
        p2_voxel: np.ndarray,
        observed: np.ndarray | None = None,
    ) -> np.ndarray:
        """Probabilities [N] in [0, 1] that the pairs (p1_voxel, p2_voxel) [N,3] are grasps.

        tsdf [X,Y,Z] as stored in `samples` (normalised, positive in free space, unobserved = 1;
        X, Y, Z multiples of 16); contacts in its continuous voxel coordinates (voxel (i,j,k)
        centred at integer (i,j,k)). observed [X,Y,Z] bool (a fused volume's weight > 0, or
        `datagen.loaders.observed_mask(sample)`): needed when the checkpoint's transform sets
        unobserved voxels to -1 (`self.transform.unobserved_negative`, on by default).
        """
        volume = torch.as_tensor(np.asarray(tsdf), device=self.device)[None, None]
        mask = None if observed is None else torch.as_tensor(np.asarray(observed, bool), device=self.device)
        x = self.transform(volume, None if mask is None else mask[None, None])
        p1 = torch.as_tensor(np.asarray(p1_voxel, np.float32), device=self.device).reshape(-1, 3)
        p2 = torch.as_tensor(np.asarray(p2_voxel, np.float32), device=self.device).reshape(-1, 3)
        if len(p1) != len(p2):
            raise ValueError(f"p1_voxel has {len(p1)} pairs, p2_voxel {len(p2)}")
        return torch.sigmoid(volume_logits(self.model, x, p1, p2, self.chunk)).cpu().numpy()


def load(path: str | Path, device: Any = None, chunk: int = 65536) -> Scorer:
    """The scorer of the checkpoint at `path` (a run's best.pt or last.pt) on `device` (default: CUDA
    when present, else CPU); `chunk` pairs go through the head at once."""
    state = load_checkpoint(Path(path))
    model = CPN()
    model.load_state_dict(state["model"])
    return Scorer(model, InputTransform.from_dict(state["transform"]), select_device(device), chunk)
