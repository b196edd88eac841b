"""What the network sees: the input transform of the stored TSDF, and the tray-symmetry augmentation.

Input transform (recorded in every checkpoint, applied identically in training and inference):
1. unobserved = -1 (`unobserved_negative`): voxels no fused frame updated (the samples' `observed`
   bit 0; in a fused tray scene those lie behind surfaces, inside or under objects) read -1,
   occupied, instead of the stored 1 that observed free space also reads. The authors mark
   voxels unobserved behind a surface the same way.
2. a 3×3×3 Gaussian smoothing of variance `smooth_variance` voxel² (0.7 as the authors; 0 = off),
   normalised to sum 1, with replicated borders (zero padding would pull the volume's faces
   towards 0, a false surface).

Augmentation (off by default): the tray is symmetric under rotations by k·90° about z and flips
in x and y; the volume and the contacts' voxel coordinates move together (`augment`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F


@dataclass(frozen=True)
class InputTransform:
    unobserved_negative: bool = True
    smooth_variance: float = 0.7

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> InputTransform:
        return cls(**data)

    def __call__(self, tsdf: torch.Tensor, observed: torch.Tensor | None) -> torch.Tensor:
        """The network input [B,1,X,Y,Z] float32 from stored TSDFs [B,1,X,Y,Z] (any float dtype) and
        their observed masks (bool, same shape; needed when `unobserved_negative`)."""
        x = tsdf.float()
        if self.unobserved_negative:
            if observed is None:
                raise ValueError(
                    "this input transform sets unobserved voxels to -1 and needs the observed mask "
                    "(the samples' `observed`, or weight > 0 of a fused volume)"
                )
            x = torch.where(observed, x, torch.full_like(x, -1.0))
        if self.smooth_variance > 0:
            x = F.conv3d(
                F.pad(x, (1,) * 6, mode="replicate"), gaussian_kernel(self.smooth_variance, x.device)
            )
        return x


def gaussian_kernel(variance: float, device: torch.device | str = "cpu") -> torch.Tensor:
    """The normalised 3×3×3 kernel exp(-|d|² / 2 variance) as a Conv3d weight [1,1,3,3,3]."""
    d = torch.arange(-1, 2, dtype=torch.float32, device=device)
    sq = d[:, None, None] ** 2 + d[None, :, None] ** 2 + d[None, None, :] ** 2
    kernel = torch.exp(-sq / (2 * variance))
    return (kernel / kernel.sum())[None, None]


def draw_augmentation(rng: np.random.Generator, rotate: bool, flip: bool) -> tuple[int, bool, bool]:
    """(k quarter turns about z, flip x, flip y) drawn uniformly from the enabled symmetries."""
    k = int(rng.integers(4)) if rotate else 0
    fx, fy = (bool(b) for b in rng.integers(2, size=2)) if flip else (False, False)
    return k, fx, fy


def augment(
    volumes: list[torch.Tensor], coords: list[torch.Tensor], k: int, flip_x: bool, flip_y: bool
) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Volumes [..., X, Y, Z] and voxel coordinates [..., 3] of one sample under flips then k·90° about z.

    A flip in x maps x → X-1-x; a quarter turn (x, y) → (Y-1-y, x) and the volume's [X, Y] → [Y, X]
    (`torch.rot90` over (x, y)); so a contact reads the same value before and after. Quarter turns
    need X = Y when volumes are batched with others.
    """
    X, Y = volumes[0].shape[-3], volumes[0].shape[-2]
    coords = [c.clone() for c in coords]
    dims = [d for d, on in ((-3, flip_x), (-2, flip_y)) if on]
    if dims:
        volumes = [v.flip(dims) for v in volumes]
    for c in coords:
        if flip_x:
            c[..., 0] = X - 1 - c[..., 0]
        if flip_y:
            c[..., 1] = Y - 1 - c[..., 1]
    for _ in range(k % 4):
        volumes = [torch.rot90(v, 1, dims=(-3, -2)) for v in volumes]
        for c in coords:
            x = c[..., 0].clone()
            c[..., 0] = Y - 1 - c[..., 1]
            c[..., 1] = x
        X, Y = Y, X
    return volumes, coords
