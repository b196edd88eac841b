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

The full-resolution level x7 is computed whole only for many pairs: it has no norm after dec7's
upsampling, so its value at a point depends on the 4×4×4 upsampled voxels around it only, and for
fewer points than 1/128 of the voxels (a training step's 512 pairs per volume; `finish` decides)
`pair_logits` applies the upsampling and the last convolution there (`sample_last_level`), the
same numbers as sampling the dense level, to rounding. That leaves out the step's largest tensors
(x7 and its upsampled input, 8 × 1.6 M values each on 128×128×96) and their gradients: the float32
step took 513 ms per volume on one thread against 1,149 with x7 whole (`datagen bench train`).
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


# The 4×4×4 voxels around a point's cell whose upsampled values x7's 3×3×3 convolution reads at the
# cell's 8 corners, as offsets from its lower corner.
_PATCH = torch.stack(torch.meshgrid(*[torch.arange(-1.0, 3.0)] * 3, indexing="ij"), -1).reshape(-1, 3)


def sample_last_level(
    half: torch.Tensor, conv: nn.Conv3d, coords: torch.Tensor, size: torch.Tensor
) -> torch.Tensor:
    """Trilinear samples [B,C,N] at `coords` [B,N,3] (voxel coordinates of the `size` grid) of
    `conv(upsample×2(half))`, x7, from `half` [B,C,X/2,Y/2,Z/2] (corner-aligned, as `sample_features`
    reads the dense level), computed on each point's 4×4×4 neighbourhood: the upsampled voxels
    around its cell, zero beyond the volume as the convolution pads, then `conv` without padding
    at the cell's 8 corners and their trilinear blend. Points beyond the corner centres read the
    border."""
    top = size - 1
    p = torch.minimum(coords.clamp(min=0), top)
    corner = torch.minimum(p.floor(), top - 1)  # the cell's lower corner; a point on the top face blends at 1
    frac = p - corner
    batch, n, _ = coords.shape
    patch = corner[:, :, None, :] + _PATCH.to(coords.device)  # [B,N,64,3]
    inside = ((patch >= 0) & (patch <= top)).all(-1).reshape(batch, 1, n * 64)
    up = sample_features(half, patch.reshape(batch, n * 64, 3), size) * inside  # the upsampled voxels
    channels = up.shape[1]
    up = up.reshape(batch, channels, n, 4, 4, 4).transpose(1, 2).reshape(batch * n, channels, 4, 4, 4)
    corners = F.conv3d(up, conv.weight, conv.bias)  # [B*N,C,2,2,2]: x7 at the cell's corners
    f = frac.reshape(batch * n, 3).to(corners.dtype)
    wx, wy, wz = (torch.stack([1 - f[:, a], f[:, a]], 1) for a in range(3))
    out = torch.einsum("pcijk,pi,pj,pk->pc", corners, wx, wy, wz)
    return out.reshape(batch, n, channels).transpose(1, 2)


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
        """The decoder levels [x4 (1/8), x5 (1/4), x6 (1/2), x7 before its upsampling and last
        convolution (1/2)] of `tsdf` [B,1,X,Y,Z]; `pair_logits` finishes x7 at the pairs."""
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
        x7_half = self.dec7[0](torch.cat([x6, e1], 1))
        return [x4, x5, x6, x7_half]

    def finish(self, levels: list[torch.Tensor], points: int | None = None) -> list[torch.Tensor]:
        """`levels` of `features` ready for `pair_logits` to score `points` contacts per volume on
        them: x7 computed whole (dec7's upsampling and last convolution) where they are more than
        1/128 of the voxels (a scene's candidates), as one neighbourhood per point then costs more,
        or always where `points` is None."""
        *coarse, half = levels
        if points is not None and points * len(_PATCH) * 2 <= half[0, 0].numel() * 8:
            return levels
        return [*coarse, self.dec7[1:](half)]

    def pair_logits(
        self, levels: list[torch.Tensor], p1: torch.Tensor, p2: torch.Tensor, size: torch.Tensor
    ) -> torch.Tensor:
        """Logits [B,N] of the pairs (p1, p2) [B,N,3] (voxel coordinates of a `size` grid) on `levels`."""
        points = torch.cat([p1, p2], 1)  # one sampling per level: each zero-fills a gradient of its size
        *dense, last = levels
        sampled = [sample_features(level, points, size) for level in dense]
        if last.shape[2:] == levels[2].shape[2:]:  # x7 not yet finished (`features`): at the points
            sampled.append(sample_last_level(last, self.dec7[2], points, size))
        else:  # finished whole (`finish`)
            sampled.append(sample_features(last, points, size))
        pairs = p1.shape[1]
        features = torch.cat([s[..., :pairs] for s in sampled] + [s[..., pairs:] for s in sampled], 1)
        batch, channels, _ = features.shape
        return self.head(features.transpose(1, 2).reshape(-1, channels)).reshape(batch, pairs)

    def forward(self, tsdf: torch.Tensor, p1: torch.Tensor, p2: torch.Tensor) -> torch.Tensor:
        size = torch.tensor(tsdf.shape[2:], dtype=p1.dtype, device=p1.device)
        return self.pair_logits(self.features(tsdf), p1, p2, size)
