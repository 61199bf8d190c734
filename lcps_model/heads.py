"""Prediction heads: per-voxel semantics, and BEV center / offset / FOG maps (SPEC §5, §7).

BEV maps live on the (rho, phi) grid, shape (B, C, R, P). Their convolutions pad phi circularly
(the grid closes on itself at phi = +-pi) and rho with zeros (the grid ends at both radii).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from lcps_model.point_encoder import scatter_max
from lcps_model.sparse import SparseConvTensor, SubMConv3d


class SemanticHead(nn.Module):
    """3x3x3 submanifold conv (with bias) from backbone features to M class logits per voxel."""

    def __init__(self, in_channels: int, num_classes: int):
        super().__init__()
        self.conv = SubMConv3d(in_channels, num_classes, 3, stride=1, padding=1, bias=True,
                               indice_key="logit_333")

    def forward(self, x: SparseConvTensor) -> Tensor:
        """SparseConvTensor with (V, C) features -> (V, M) float32 logits, rows as ``x``."""
        return self.conv(x).features


def bev_max_pool(voxel_features: Tensor, voxel_indices: Tensor, batch_size: int,
                 grid_shape: tuple[int, int, int]) -> Tensor:
    """Max over z of the voxel features, as a dense BEV map, without the dense 3D tensor.

    Equals ``dense.max(dim=z)`` of the dense (B, C, R, P, Z) tensor whose empty voxels are zeros
    (what the official code computes from ``.dense()``): a column with at least one empty cell
    includes a 0 in its maximum, a fully occupied column does not, an empty column is 0.

    Args:
        voxel_features: (V, C) float features.
        voxel_indices: (V, 4) int [b, r, p, z] unique sites.
        batch_size: B.
        grid_shape: (R, P, Z) cells.

    Returns:
        (B, C, R, P) float map on the device of ``voxel_features``.
    """
    r_n, p_n, z_n = grid_shape
    c = voxel_features.shape[1]
    idx = voxel_indices.long()
    column = (idx[:, 0] * r_n + idx[:, 1]) * p_n + idx[:, 2]  # (V,)
    cells = batch_size * r_n * p_n
    bev = scatter_max(voxel_features, column, cells)  # (B*R*P, C), -inf where empty
    filled = torch.bincount(column, minlength=cells)  # (B*R*P,)
    bev = torch.where((filled < z_n)[:, None], bev.clamp_min(0.0), bev)
    return bev.reshape(batch_size, r_n, p_n, c).permute(0, 3, 1, 2).contiguous()  # (B, C, R, P)


class PolarConv2d(nn.Module):
    """k x k 2D conv on a (B, C, R, P) map: circular padding along P (phi), zeros along R (rho)."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3, bias: bool = True):
        super().__init__()
        if kernel_size % 2 != 1:
            raise ValueError(f"PolarConv2d needs an odd kernel_size; got {kernel_size}")
        self.pad = kernel_size // 2
        self.conv = nn.Conv2d(in_channels, out_channels, kernel_size, padding=(self.pad, 0), bias=bias)

    def forward(self, x: Tensor) -> Tensor:
        """(B, C_in, R, P) -> (B, C_out, R, P)."""
        if self.pad:
            x = F.pad(x, (self.pad, self.pad, 0, 0), mode="circular")  # pads the last dim, P
        return self.conv(x)


class BevHead(nn.Module):
    """Stack of (PolarConv2d 3x3, BN, ReLU) layers, then a 1x1 conv to ``out_channels``.

    Args:
        in_channels: width of the BEV feature map.
        hidden: widths of the 3x3 layers.
        out_channels: 1 for center / FOG, 2 for offsets.
        sigmoid: squash the output into (0, 1) (the center heatmap).
    """

    def __init__(self, in_channels: int, hidden: tuple[int, ...], out_channels: int, sigmoid: bool = False):
        super().__init__()
        layers: list[nn.Module] = []
        prev = in_channels
        for w in hidden:
            layers += [PolarConv2d(prev, w, 3, bias=False), nn.BatchNorm2d(w), nn.ReLU()]
            prev = w
        layers.append(nn.Conv2d(prev, out_channels, 1))
        self.net = nn.Sequential(*layers)
        self.sigmoid = sigmoid

    def forward(self, bev: Tensor) -> Tensor:
        """(B, C, R, P) float32 -> (B, out_channels, R, P) float32."""
        out = self.net(bev)
        return out.sigmoid() if self.sigmoid else out
