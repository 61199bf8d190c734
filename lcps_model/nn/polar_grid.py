"""Polar-cell arithmetic of the cylindrical grid, in one place: points to (rho, phi, z), continuous
cell coordinates, integer cells, the clipped BEV coordinates of the instance targets, and the
circular phi difference (docs/design.md, Network, Voxels).

Cell ``i`` along an axis spans ``[min + i * size, min + (i + 1) * size)``; points outside the
range are clipped into the border cells, for the voxels and the targets alike.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from lcps_model.nn.config import GridConfig


def to_polar(xyz: Tensor) -> Tensor:
    """(N, 3) float xyz in the LiDAR frame, metres -> (N, 3) float64 (rho metres, phi radians in
    ``[-pi, pi]`` from ``atan2(y, x)``, z metres). Computed in float64 so cell edges do not depend
    on float32 rounding."""
    p = xyz.double()
    rho = torch.sqrt(p[:, 0] ** 2 + p[:, 1] ** 2)
    phi = torch.atan2(p[:, 1], p[:, 0])
    return torch.stack((rho, phi, p[:, 2]), dim=1)


def continuous_cells(polar: Tensor, grid: GridConfig) -> Tensor:
    """(N, 3) float64 polar points -> (N, 3) float64 ``(value - min) / cell_size`` per axis, unclipped
    (``floor`` is the cell of a point inside the grid)."""
    lo = torch.tensor(grid.min_bound, dtype=torch.float64, device=polar.device)
    size = torch.tensor(grid.cell_size, dtype=torch.float64, device=polar.device)
    return (polar.double() - lo) / size


def cell_index(polar: Tensor, grid: GridConfig) -> Tensor:
    """(N, 3) float64 polar points -> (N, 3) int64 (rho, phi, z) cells, clipped into the grid."""
    cells = torch.tensor(grid.shape, dtype=torch.int64, device=polar.device)
    # Clip in float before the cast: a far-away point would overflow int64.
    cell = torch.floor(continuous_cells(polar, grid)).clamp_min(0.0)
    return torch.minimum(cell, (cells - 1).double()).long()


def cell_centres(index: Tensor, grid: GridConfig) -> Tensor:
    """(N, 3) int64 cells -> (N, 3) float64 polar coordinates of their centres."""
    lo = torch.tensor(grid.min_bound, dtype=torch.float64, device=index.device)
    size = torch.tensor(grid.cell_size, dtype=torch.float64, device=index.device)
    return (index.double() + 0.5) * size + lo


def bev_cells(xyz: Tensor, grid: GridConfig) -> Tensor:
    """Continuous BEV cell coordinates of points.

    Args:
        xyz: (N, 3) float32, LiDAR frame, metres.
        grid: the cylindrical grid.

    Returns:
        (N, 2) float32 (rho, phi) in cell units, clipped into ``[0, R) x [0, P)`` in float64 as the
        voxels clip out-of-range points into the border cells (the float32 cast may round the top
        edge up to R or P; the instance targets clamp again).
    """
    c = continuous_cells(to_polar(xyz), grid)
    r = c[:, 0].clamp(0.0, math.nextafter(grid.shape[0], 0.0))
    a = c[:, 1].clamp(0.0, math.nextafter(grid.shape[1], 0.0))
    return torch.stack([r, a], dim=1).float()


def wrap_phi(delta: Tensor, num_phi: int) -> Tensor:
    """Wrap phi differences (any shape, float, cells) into ``[-P/2, P/2)``, negatives included."""
    half = num_phi / 2.0
    wrapped = torch.remainder(delta + half, num_phi) - half
    # float rounding can make remainder return the period itself for tiny negative inputs
    return torch.where(wrapped >= half, wrapped - num_phi, wrapped)
