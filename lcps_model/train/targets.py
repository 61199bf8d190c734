"""Training targets: voxel semantic labels and BEV instance targets (docs/design.md, Losses).

Conventions shared with ``lcps_model.infer.postprocess``:

* BEV grid: ``(R, P)`` cells over (rho, phi); phi is periodic with period ``P`` cells.
* Continuous cell coordinates: cell ``i`` spans ``[i, i + 1)``, so its centre is at ``i + 0.5``.
* Offsets are ``centre - cell_centre`` in cells (channel 0 = rho, 1 = phi), the phi component
  wrapped into ``[-P/2, P/2)``. Post-processing therefore adds offsets to integer cell indices
  and compares with integer centre cells (both frames are shifted by the same 0.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from lcps_model.nn.polar_grid import wrap_phi


def _require(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


def voxel_labels(
    voxel_of_point: Tensor,
    point_labels: Tensor,
    num_voxels: int,
    num_classes: int,
    ignore_index: int = 0,
) -> Tensor:
    """Semantic label of each voxel by majority vote of its points.

    Policy (differs from official Cylinder3D, which takes the plain majority including ignore):
    ignore points do not vote, so a voxel is ``ignore_index`` only when all of its points are
    ignore (or it has no points). Ties go to the smallest class id.

    Args:
        voxel_of_point: (N,) int64 voxel row of each point, in ``[0, num_voxels)``.
        point_labels: (N,) int64 class of each point, in ``[0, num_classes)``.
        num_voxels: V, number of voxels.
        num_classes: M, number of classes including the ignore class.
        ignore_index: the class that never wins while another label is present.

    Returns:
        (V,) int64 voxel labels, on the device of ``point_labels``.
    """
    _require(voxel_of_point.ndim == 1 and voxel_of_point.shape == point_labels.shape,
             f"voxel_of_point {tuple(voxel_of_point.shape)} and point_labels "
             f"{tuple(point_labels.shape)} must both be (N,)")
    _require(0 <= ignore_index < num_classes,
             f"ignore_index {ignore_index} must be in [0, num_classes={num_classes})")
    if voxel_of_point.numel():
        _require(int(voxel_of_point.min()) >= 0 and int(voxel_of_point.max()) < num_voxels,
                 f"voxel_of_point must lie in [0, {num_voxels}); got "
                 f"[{int(voxel_of_point.min())}, {int(voxel_of_point.max())}]")
        _require(int(point_labels.min()) >= 0 and int(point_labels.max()) < num_classes,
                 f"point_labels must lie in [0, {num_classes}); got "
                 f"[{int(point_labels.min())}, {int(point_labels.max())}]")
    key = voxel_of_point.long() * num_classes + point_labels.long()
    counts = torch.bincount(key, minlength=num_voxels * num_classes)
    counts = counts.view(num_voxels, num_classes)
    counts[:, ignore_index] = 0
    labels = counts.argmax(dim=1)  # first maximum: ties -> smallest class id
    return torch.where(counts.sum(dim=1) > 0, labels, torch.full_like(labels, ignore_index))


@dataclass(frozen=True)
class BevTargets:
    """BEV targets of a batch over the (rho, phi) grid.

    Attributes:
        center: (B, 1, R, P) float32 heatmap in [0, 1]; 1 at each instance's centre cell.
        offset: (B, 2, R, P) float32 ``centre - cell_centre`` in cells (rho, phi); 0 outside
            ``offset_mask``.
        offset_mask: (B, 1, R, P) bool, cells holding points of a thing instance.
        foreground: (B, 1, R, P) float32 FOG target, 1 where a cell holds any thing point
            (with or without an instance id).
        occupied: (B, 1, R, P) bool, cells holding any point.
    """

    center: Tensor
    offset: Tensor
    offset_mask: Tensor
    foreground: Tensor
    occupied: Tensor


def instance_centers(
    points_rho_phi_cells: Tensor, instance_index: Tensor, num_instances: int, num_phi: int
) -> Tensor:
    """Centre of each instance: mean rho, circular mean phi, in continuous cell coordinates.

    Args:
        points_rho_phi_cells: (N, 2) float continuous (rho, phi) cell coordinates.
        instance_index: (N,) int64 instance row in ``[0, K)`` of each point.
        num_instances: K.
        num_phi: P, the period of phi in cells.

    Returns:
        (K, 2) float32 centres; phi in ``[0, P)``. Instances spanning the phi seam get the
        centre on the seam, not on the opposite side of the sensor.
    """
    pts = points_rho_phi_cells.float()
    ones = torch.ones_like(pts[:, 0])
    count = torch.zeros(num_instances, device=pts.device).index_add_(0, instance_index, ones)
    count = count.clamp_min(1.0)
    rho = torch.zeros_like(count).index_add_(0, instance_index, pts[:, 0]) / count
    angle = pts[:, 1] * (2.0 * math.pi / num_phi)
    cos = torch.zeros_like(count).index_add_(0, instance_index, torch.cos(angle))
    sin = torch.zeros_like(count).index_add_(0, instance_index, torch.sin(angle))
    phi = torch.remainder(torch.atan2(sin, cos) * (num_phi / (2.0 * math.pi)), num_phi)
    return torch.stack([rho, phi], dim=1)


def bev_instance_targets(
    points_rho_phi_cells: Tensor,
    grid_rp: Tensor,
    batch_index: Tensor,
    instance_ids: Tensor,
    is_thing: Tensor,
    batch_size: int,
    grid: tuple[int, int],
    sigma: float = 5.0,
    truncate: float = 3.0,
) -> BevTargets:
    """Center heatmap, offset, and foreground targets (Panoptic-PolarNet style, docs/design.md, Losses).

    An instance is a (frame, instance id) pair of thing points with ``instance_id > 0``. Its
    centre is the mean of its points (circular mean in phi); the heatmap is the maximum over
    instances of ``exp(-d^2 / (2 sigma^2))`` with ``d`` the distance in cells from the centre's
    cell (phi distance wrapping), truncated to zero beyond ``truncate * sigma`` cells per axis.
    A cell holding points of several instances takes its offset from the instance with the most
    points there (ties: the lowest instance row).

    Args:
        points_rho_phi_cells: (N, 2) float continuous (rho, phi) cell coordinates of each point
            (``lcps_model.nn.polar_grid.bev_cells``); rho is clamped into ``[0, R)``, phi taken modulo P.
        grid_rp: (N, 2) int64 BEV cell (rho, phi) of each point, in ``[0, R) x [0, P)``.
        batch_index: (N,) int64 frame of each point, in ``[0, batch_size)``.
        instance_ids: (N,) int64 instance id, 0 = none, unique within a frame (any magnitude).
        is_thing: (N,) bool, the point's semantic class is a thing class.
        batch_size: B.
        grid: (R, P) BEV grid size in cells.
        sigma: Gaussian standard deviation in cells.
        truncate: Gaussian window half-width in units of sigma.

    Returns:
        ``BevTargets`` on the device of ``grid_rp``.
    """
    num_rho, num_phi = int(grid[0]), int(grid[1])
    n = grid_rp.shape[0]
    _require(grid_rp.shape == (n, 2) and points_rho_phi_cells.shape == (n, 2),
             f"grid_rp {tuple(grid_rp.shape)} and points_rho_phi_cells "
             f"{tuple(points_rho_phi_cells.shape)} must both be (N, 2)")
    for name, t in (("batch_index", batch_index), ("instance_ids", instance_ids),
                    ("is_thing", is_thing)):
        _require(t.shape == (n,), f"{name} has shape {tuple(t.shape)}, expected ({n},)")
    _require(is_thing.dtype == torch.bool, f"is_thing must be bool; got {is_thing.dtype}")
    _require(sigma > 0 and truncate > 0, f"sigma {sigma} and truncate {truncate} must be > 0")
    if n:
        _require(bool((grid_rp[:, 0] >= 0).all() & (grid_rp[:, 0] < num_rho).all()
                      & (grid_rp[:, 1] >= 0).all() & (grid_rp[:, 1] < num_phi).all()),
                 f"grid_rp must lie in [0, {num_rho}) x [0, {num_phi}); clip points first")
        _require(int(batch_index.min()) >= 0 and int(batch_index.max()) < batch_size,
                 f"batch_index must lie in [0, {batch_size})")
    device = grid_rp.device
    cells = num_rho * num_phi
    flat = batch_index.long() * cells + grid_rp[:, 0].long() * num_phi + grid_rp[:, 1].long()
    shape = (batch_size, 1, num_rho, num_phi)

    foreground = torch.zeros(batch_size * cells, dtype=torch.float32, device=device)
    foreground[flat[is_thing]] = 1.0

    sel = is_thing & (instance_ids > 0)
    # Clipped points sit in the border cells; clamping rho keeps centres and offsets inside too.
    coords = points_rho_phi_cells[sel].float()
    coords = torch.stack([coords[:, 0].clamp(0.0, num_rho - 1e-3), coords[:, 1]], dim=1)
    # One int64 key per (frame, instance id): torch.unique on it is far faster than unique(dim=0)
    # and sorts the same way (frame first, then id).
    ids = instance_ids[sel].long()
    ids = ids - (int(ids.min()) if ids.numel() else 0)
    span = int(ids.max()) + 1 if ids.numel() else 1
    keys, inst = torch.unique(batch_index[sel].long() * span + ids, return_inverse=True)
    k = keys.shape[0]
    centers = instance_centers(coords, inst, k, num_phi)
    inst_batch = keys // span

    center = _gaussian_heatmap(centers, inst_batch, batch_size, num_rho, num_phi, sigma, truncate)

    # The instance owning each cell: most points in the cell, ties to the lowest row.
    sel_flat = flat[sel]
    cell_inst, pair_count = torch.unique(sel_flat * max(k, 1) + inst, return_counts=True)
    pair_cell, pair_inst = cell_inst // max(k, 1), cell_inst % max(k, 1)
    best = torch.zeros(batch_size * cells, dtype=pair_count.dtype, device=device)
    best.scatter_reduce_(0, pair_cell, pair_count, reduce="amax")
    winner = pair_count == best[pair_cell]
    owner = torch.full((batch_size * cells,), k, dtype=torch.long, device=device)
    owner.scatter_reduce_(0, pair_cell[winner], pair_inst[winner], reduce="amin")
    mask = owner < k

    offset = torch.zeros(2, batch_size * cells, dtype=torch.float32, device=device)
    owned = mask.nonzero().squeeze(1)
    rem = owned % cells
    cell_centre = torch.stack([rem // num_phi, rem % num_phi], dim=1).float() + 0.5
    delta = centers[owner[owned]] - cell_centre
    delta[:, 1] = wrap_phi(delta[:, 1], num_phi)
    offset[:, owned] = delta.t()
    offset = offset.view(2, batch_size, num_rho, num_phi).permute(1, 0, 2, 3).contiguous()

    return BevTargets(
        center=center,
        offset=offset,
        offset_mask=mask.view(shape),
        foreground=foreground.view(shape),
        occupied=bev_occupancy(grid_rp, batch_index, batch_size, grid),
    )


def _gaussian_heatmap(
    centers: Tensor, inst_batch: Tensor, batch_size: int, num_rho: int, num_phi: int,
    sigma: float, truncate: float,
) -> Tensor:
    """(B, 1, R, P) max over instances of a truncated Gaussian at each centre's cell."""
    device = centers.device
    radius = int(math.ceil(truncate * sigma))
    # A window wider than the phi period would revisit cells; amax keeps the nearest copy.
    steps = torch.arange(-radius, radius + 1, device=device)
    dr, dp = torch.meshgrid(steps, steps, indexing="ij")
    dr, dp = dr.reshape(-1), dp.reshape(-1)
    value = torch.exp(-(dr * dr + dp * dp).float() / (2.0 * sigma * sigma))
    cr = centers[:, 0].floor().long().clamp(0, num_rho - 1)
    cp = centers[:, 1].floor().long().remainder(num_phi)
    r = cr[:, None] + dr[None, :]
    p = torch.remainder(cp[:, None] + dp[None, :], num_phi)
    inside = (r >= 0) & (r < num_rho)
    flat = (inst_batch[:, None] * num_rho + r) * num_phi + p
    heat = torch.zeros(batch_size * num_rho * num_phi, dtype=torch.float32, device=device)
    heat.scatter_reduce_(0, flat[inside], value.expand_as(flat)[inside], reduce="amax")
    return heat.view(batch_size, 1, num_rho, num_phi)


def bev_occupancy(
    grid_rp: Tensor, batch_index: Tensor, batch_size: int, grid: tuple[int, int]
) -> Tensor:
    """(B, 1, R, P) bool, BEV cells holding at least one point (``grid_rp`` (N, 2) int64)."""
    num_rho, num_phi = int(grid[0]), int(grid[1])
    flat = (batch_index.long() * num_rho + grid_rp[:, 0].long()) * num_phi + grid_rp[:, 1].long()
    occ = torch.zeros(batch_size * num_rho * num_phi, dtype=torch.bool, device=grid_rp.device)
    occ[flat] = True
    return occ.view(batch_size, 1, num_rho, num_phi)
