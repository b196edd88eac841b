"""The CPN (paper §3.3, after VPN): a 3D fully convolutional encoder-decoder over the TSDF, features
sampled trilinearly at both contacts at four decoder scales, and a shared MLP giving one logit per pair.

Layers (facts of the authors' release; 4,160,873 parameters). Conv block = Conv3d k3 pad1 →
GroupNorm(min(C, 16), C) → LeakyReLU(0.01), bias only without a norm. Encoder 1→16 s2 (1/2);
16→32 s2 + 3× 32→32 (1/4); 32→64 s2 + 3× 64→64 (1/8); 64→128 s2, 128→256, 256→256 (1/16).
Decoder blocks: conv, trilinear ×2 (align_corners=True), conv; skips concatenate [decoder, encoder]:
256→64 ↑ 64→64 = x4 (1/8); [x4, enc 1/8] 128→32 ↑ 32→32 = x5 (1/4); [x5, enc 1/4] 64→16 ↑ 16→16
= x6 (1/2); [x6, enc 1/2] 32→8 ↑ then 8→8 with bias, no norm or activation = x7 (full).
Head on [features(p1), features(p2)] (2 × (64 + 32 + 16 + 8) = 240 channels), a shared MLP (the
release's 1×1 convolutions, as Linear layers on each pair): 240→128→128 with GroupNorm(16) and
LeakyReLU, 128→128 with bias and LeakyReLU, 128→1 with bias: a logit, no activation (the release's
LeakyReLU on it is a mistake, not copied). The head's GroupNorm statistics are each pair's own
(over the 8 channels of a group), where the release's are over the group's channels of all the
pairs of a volume: a pair's score then does not depend on which other pairs are scored with it,
on how many, or on padding, so inference in chunks gives the training numbers. Same parameters.

Coordinates: contacts are continuous voxel coordinates of the input volume [X,Y,Z] as in
`samples` (`p1_voxel`): voxel (i, j, k) centred at integer (i, j, k), so the volume spans
[0, X-1] × [0, Y-1] × [0, Z-1] between its corner centres. Every feature level is sampled at the
same normalised point 2c/(n-1) - 1 (grid_sample, align_corners=True): corner centres map to each
level's corner centres, the geometry the decoder's align_corners upsampling gives its levels.
Points beyond the corner centres read the border.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

NUM_PARAMETERS = 4_160_873
FEATURE_CHANNELS = (64, 32, 16, 8)  # x4, x5, x6, x7
DIVISOR = 16  # volume sides must be multiples of this (four stride-2 levels)


def conv_block(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    """Conv3d k3 pad1 (no bias) → GroupNorm(min(C, 16), C) → LeakyReLU(0.01)."""
    return nn.Sequential(
        nn.Conv3d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
        nn.GroupNorm(min(c_out, 16), c_out),
        nn.LeakyReLU(0.01),
    )


def _upsample() -> nn.Upsample:
    return nn.Upsample(scale_factor=2, mode="trilinear", align_corners=True)


def sample_features(volume: torch.Tensor, coords: torch.Tensor, size: torch.Tensor) -> torch.Tensor:
    """Trilinear samples [B,C,N] of `volume` [B,C,X',Y',Z'] at voxel coordinates `coords` [B,N,3] of
    a grid of `size` (X, Y, Z) voxels (the input's), corner-aligned to the volume (module docstring)."""
    normalised = 2.0 * coords / (size - 1).clamp(min=1) - 1.0
    # grid_sample's last grid axis indexes the volume's last dimension first: (z, y, x).
    grid = normalised.flip(-1)[:, :, None, None, :].to(volume.dtype)
    out = F.grid_sample(volume, grid, mode="bilinear", padding_mode="border", align_corners=True)
    return out[:, :, :, 0, 0]


class CPN(nn.Module):
    """Contact point network: `forward(tsdf [B,1,X,Y,Z], p1 [B,N,3], p2 [B,N,3]) -> logits [B,N]`."""

    def __init__(self) -> None:
        super().__init__()
        self.enc1 = conv_block(1, 16, 2)
        self.enc2 = nn.Sequential(conv_block(16, 32, 2), *(conv_block(32, 32) for _ in range(3)))
        self.enc3 = nn.Sequential(conv_block(32, 64, 2), *(conv_block(64, 64) for _ in range(3)))
        self.enc4 = nn.Sequential(conv_block(64, 128, 2), conv_block(128, 256), conv_block(256, 256))
        self.dec4 = nn.Sequential(conv_block(256, 64), _upsample(), conv_block(64, 64))
        self.dec5 = nn.Sequential(conv_block(128, 32), _upsample(), conv_block(32, 32))
        self.dec6 = nn.Sequential(conv_block(64, 16), _upsample(), conv_block(16, 16))
        self.dec7 = nn.Sequential(conv_block(32, 8), _upsample(), nn.Conv3d(8, 8, 3, padding=1))
        pair = 2 * sum(FEATURE_CHANNELS)
        self.head = nn.Sequential(  # applied to each pair alone: [pairs, channels]
            nn.Linear(pair, 128, bias=False),
            nn.GroupNorm(16, 128),
            nn.LeakyReLU(0.01),
            nn.Linear(128, 128, bias=False),
            nn.GroupNorm(16, 128),
            nn.LeakyReLU(0.01),
            nn.Linear(128, 128),
            nn.LeakyReLU(0.01),
            nn.Linear(128, 1),
        )

    def features(self, tsdf: torch.Tensor) -> list[torch.Tensor]:
        """The decoder levels [x4 (1/8), x5 (1/4), x6 (1/2), x7 (full)] of `tsdf` [B,1,X,Y,Z]."""
        if tsdf.dim() != 5 or tsdf.shape[1] != 1 or any(n % DIVISOR for n in tsdf.shape[2:]):
            raise ValueError(
                f"CPN input must be [B, 1, X, Y, Z], X, Y, Z multiples of {DIVISOR}; got {list(tsdf.shape)}"
            )
        e1 = self.enc1(tsdf)
        e2 = self.enc2(e1)
        e3 = self.enc3(e2)
        x4 = self.dec4(self.enc4(e3))
        x5 = self.dec5(torch.cat([x4, e3], 1))
        x6 = self.dec6(torch.cat([x5, e2], 1))
        x7 = self.dec7(torch.cat([x6, e1], 1))
        return [x4, x5, x6, x7]

    def pair_logits(
        self, levels: list[torch.Tensor], p1: torch.Tensor, p2: torch.Tensor, size: torch.Tensor
    ) -> torch.Tensor:
        """Logits [B,N] of the pairs (p1, p2) [B,N,3] (voxel coordinates of a `size` grid) on `levels`."""
        features = torch.cat([sample_features(level, p, size) for p in (p1, p2) for level in levels], 1)
        batch, channels, pairs = features.shape
        return self.head(features.transpose(1, 2).reshape(-1, channels)).reshape(batch, pairs)

    def forward(self, tsdf: torch.Tensor, p1: torch.Tensor, p2: torch.Tensor) -> torch.Tensor:
        size = torch.tensor(tsdf.shape[2:], dtype=p1.dtype, device=p1.device)
        return self.pair_logits(self.features(tsdf), p1, p2, size)
