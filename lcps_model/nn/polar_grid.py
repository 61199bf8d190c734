"""Polar-cell arithmetic of the cylindrical grid, in one place: points to (rho, phi, z), continuous
cell coordinates, integer cells, and the circular phi difference (docs/design.md, Network, Voxels).

Cell ``i`` along an axis spans ``[min + i * size, min + (i + 1) * size)`` with ``size = (max - min) /
cells``; points outside the range are clipped into the border cells, for the voxels and the targets
alike. :func:`point_cells` is the one place that picks the grid's arithmetic (``GridConfig.arithmetic``):
"float64" (:func:`to_polar`, :func:`cell_index`, :func:`cell_centres`) or "official" (the official
loader's float32 polar coordinates and 1e-8-shifted lower bound).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from lcps_model.nn.config import GridConfig

OFFICIAL_BOUND_SHIFT = 1e-8
"""The official loader adds this to every lower bound (rho, phi, z) before clipping and flooring, so
its cell ``i`` spans ``[min + 1e-8 + i * size, min + 1e-8 + (i + 1) * size)``."""


@dataclass(frozen=True)
class PointCells:
    """The cells of points and the polar coordinates their features use.

    Attributes:
        polar: (N, 3) float64 (rho metres, phi radians, z metres) of each point, unclipped; under the
            official arithmetic these are float32 values held in float64.
        index: (N, 3) int64 (rho, phi, z) cell of each point, clipped into the grid.
        centre: (N, 3) float64 polar coordinates of the centre of each point's cell.
    """

    polar: Tensor
    index: Tensor
    centre: Tensor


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


def _float64_cells(xyz: Tensor, grid: GridConfig) -> PointCells:
    polar = to_polar(xyz)
    index = cell_index(polar, grid)
    return PointCells(polar, index, cell_centres(index, grid))


def _sqrt_float32(square: Tensor) -> Tensor:
    """Correctly rounded float32 square root of a float32 tensor >= 0, as numpy's ``np.sqrt``.

    torch's CPU ``sqrt`` is not always correctly rounded (float32 or float64), so the float64 root
    rounded to float32 is moved by one float32 step where the exact midpoints to its neighbours,
    squared exactly in float64 (25-bit values), say the true root lies beyond them.
    """
    root = torch.sqrt(square.double()).float()
    r64, s64 = root.double(), square.double()
    up = torch.nextafter(root, torch.full_like(root, math.inf))
    down = torch.nextafter(root, torch.zeros_like(root))
    mid_up, mid_down = (r64 + up.double()) * 0.5, (r64 + down.double()) * 0.5
    above = mid_up * mid_up < s64
    below = mid_down * mid_down > s64
    return torch.where(above, up, torch.where(below, down, root))


def _official_cells(xyz: Tensor, grid: GridConfig) -> PointCells:
    # The official loader (docs/design.md, Network, Voxels): rho and phi of the float32 points in
    # float32 (x * x + y * y, sqrt, atan2), then everything in float64 against float64 bounds: clip
    # to [min + 1e-8, max], subtract min + 1e-8, divide by (max - min) / cells, floor.
    p = xyz.float()
    rho = _sqrt_float32(p[:, 0] * p[:, 0] + p[:, 1] * p[:, 1])
    phi = torch.atan2(p[:, 1], p[:, 0])
    polar = torch.stack((rho, phi, p[:, 2]), dim=1).double()  # (N, 3) float32 values
    lo = torch.tensor([b + OFFICIAL_BOUND_SHIFT for b in grid.min_bound], dtype=torch.float64, device=xyz.device)
    hi = torch.tensor(grid.max_bound, dtype=torch.float64, device=xyz.device)
    size = torch.tensor(grid.cell_size, dtype=torch.float64, device=xyz.device)
    cells = torch.tensor(grid.shape, dtype=torch.int64, device=xyz.device)
    cell = torch.floor((torch.minimum(torch.maximum(polar, lo), hi) - lo) / size)
    # A no-op on the official grids; keeps a degenerate grid (1e-8 of a cell) inside.
    index = torch.minimum(cell.long(), cells - 1)
    return PointCells(polar, index, (index.double() + 0.5) * size + lo)


_ARITHMETIC: dict[str, Callable[[Tensor, GridConfig], PointCells]] = {
    "float64": _float64_cells,
    "official": _official_cells,
}


def point_cells(xyz: Tensor, grid: GridConfig) -> PointCells:
    """Cells and polar coordinates of points, in the grid's arithmetic (``grid.arithmetic``).

    "float64": rho, phi and z in float64 from the float32 points, cell ``floor((p - min) / size)``
    clipped into ``[0, cells - 1]``, centre ``(i + 0.5) * size + min``. "official": rho and phi in
    float32 (the official loader's ``cart2polar`` on float32 points), clipped to
    ``[min + 1e-8, max]`` in float64, cell ``floor((p - (min + 1e-8)) / size)``, centre
    ``(i + 0.5) * size + min + 1e-8``. Both use ``size = (max - min) / cells``.

    Args:
        xyz: (N, 3) float32 points in the LiDAR frame, metres; finite.
        grid: the cylindrical grid.

    Returns:
        ``PointCells`` on the device of ``xyz``; ``xyz`` is not modified.
    """
    return _ARITHMETIC[grid.arithmetic](xyz, grid)


def wrap_phi(delta: Tensor, num_phi: int) -> Tensor:
    """Wrap phi differences (any shape, float, cells) into ``[-P/2, P/2)``, negatives included."""
    half = num_phi / 2.0
    wrapped = torch.remainder(delta + half, num_phi) - half
    # float rounding can make remainder return the period itself for tiny negative inputs
    return torch.where(wrapped >= half, wrapped - num_phi, wrapped)
