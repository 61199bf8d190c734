"""Tests of lcps_model.train.targets: the official voxel vote and the official BEV instance targets
(hand cases; the comparison with the official code's own targets is test_official_targets.py)."""

from __future__ import annotations

import math

import pytest
import torch

from lcps_model.nn.config import GridConfig
from lcps_model.nn.polar_grid import continuous_cells, wrap_phi
from lcps_model.train.targets import (
    bev_instance_targets,
    bev_occupancy,
    heatmap_radius,
    instance_centers,
    voxel_labels,
)

R, P = 20, 30
# One metre per rho cell, 12 degrees per phi cell: cell coordinates are easy to write by hand.
GRID = GridConfig(shape=(R, P, 1), rho_range=(0.0, float(R)), phi_range=(-math.pi, math.pi))


def _xy(cells) -> torch.Tensor:
    """(N, 2) continuous (rho, phi) cell coordinates of GRID -> (N, 2) float64 x, y in metres."""
    c = torch.as_tensor(cells, dtype=torch.float64).reshape(-1, 2)
    rho = c[:, 0]
    phi = c[:, 1] * (2 * math.pi / P) - math.pi
    return torch.stack([rho * torch.cos(phi), rho * torch.sin(phi)], dim=1)


def _targets(cells, ids, thing=None, batch=None, batch_size=1, **kw):
    cells = torch.tensor(cells, dtype=torch.float64)
    ids = torch.tensor(ids, dtype=torch.long)
    thing = torch.ones(len(ids), dtype=torch.bool) if thing is None else torch.tensor(thing)
    batch = torch.zeros(len(ids), dtype=torch.long) if batch is None else torch.tensor(batch)
    return bev_instance_targets(_xy(cells).float(), cells.floor().long(), batch, ids, thing, batch_size, GRID, **kw)


def _centre_cells(cells) -> torch.Tensor:
    """The official centre of a group of points given in cell coordinates (polar of the xy mean)."""
    xy = _xy(cells)
    return instance_centers(xy, torch.zeros(xy.shape[0], dtype=torch.long), 1, GRID)[0]


def test_official_vote_noise_votes_and_loses_ties():
    voxel = torch.tensor([0, 0, 0, 1, 1, 1, 2, 4, 4, 5, 5])
    label = torch.tensor([1, 1, 2, 0, 0, 3, 0, 2, 1, 0, 3])
    out = voxel_labels(voxel, label, num_voxels=6, num_classes=4, ignore_index=0)
    # voxel 1: noise has the majority and wins (it is a class); voxel 3 has no points; voxel 4 ties
    # 1:1 -> smallest class id; voxel 5 ties noise : class 3 -> the real class (noise is last).
    assert out.tolist() == [1, 0, 0, 0, 1, 3]
    assert out.dtype == torch.int64


def test_vote_with_noise_ignored():
    voxel = torch.tensor([0, 0, 0, 1, 1, 1, 2, 4, 4])
    label = torch.tensor([1, 1, 2, 0, 0, 3, 0, 2, 1])
    out = voxel_labels(voxel, label, num_voxels=5, num_classes=4, ignore_index=0, noise_trained=False)
    # voxel 1: ignore is the plain majority but does not vote; ties -> smallest class id.
    assert out.tolist() == [1, 3, 0, 0, 1]


def test_voxel_labels_rejects_out_of_range():
    with pytest.raises(ValueError, match="point_labels"):
        voxel_labels(torch.tensor([0]), torch.tensor([5]), 1, 4)
    with pytest.raises(ValueError, match="voxel_of_point"):
        voxel_labels(torch.tensor([3]), torch.tensor([1]), 2, 4)


def test_wrap_phi_negative_and_range():
    d = torch.tensor([-29.0, -16.0, -15.0, 14.9, 15.0, 44.0])
    assert torch.allclose(wrap_phi(d, 30), torch.tensor([1.0, 14.0, -15.0, 14.9, -15.0, 14.0]))


def test_window_is_six_sigma_plus_three():
    assert heatmap_radius(5.0) == 16 and 2 * heatmap_radius(5.0) + 1 == 33
    assert heatmap_radius(2.0) == 7


def test_gaussian_peak_one_and_wraps_in_phi():
    t = _targets([[10.5, 0.5]], [3], sigma=5.0)
    heat = t.center[0, 0]
    assert heat[10, 0] == 1.0 and heat.max() == 1.0
    # Cells on either side of the seam are equally far from the centre.
    assert torch.allclose(heat[10, P - 3], heat[10, 3])
    assert torch.isclose(heat[10, P - 1], torch.tensor(math.exp(-1 / 50)))
    assert torch.isclose(heat[12, P - 2], torch.tensor(math.exp(-8 / 50)))


def test_heatmap_is_max_over_instances_of_the_official_window():
    sigma = 2.0
    t = _targets([[4.5, 5.5], [9.5, 8.5], [15.2, 27.9]], [1, 2, 9], sigma=sigma)
    rr, pp = torch.meshgrid(torch.arange(R), torch.arange(P), indexing="ij")
    ref = torch.zeros(R, P)
    for cr, cp in [(4, 5), (9, 8), (15, 27)]:
        dr, dp = (rr - cr).float(), wrap_phi((pp - cp).float(), P)
        g = torch.exp(-(dr**2 + dp**2) / (2 * sigma**2))
        g[(dr.abs() > 7) | (dp.abs() > 7)] = 0.0  # the window: 3 sigma + 1 cells either side
        ref = torch.maximum(ref, g)
    assert torch.allclose(t.center[0, 0], ref, atol=1e-6)


def test_centre_is_the_polar_of_the_cartesian_mean():
    # Two points at the same radius, 90 degrees apart: the Cartesian mean lies inside the arc, at
    # rho * cos(45 deg), not at the mean radius.
    cells = [[10.0, 0.0], [10.0, 7.5]]
    c = _centre_cells(cells)
    assert math.isclose(float(c[0]), 10.0 * math.cos(math.pi / 4), rel_tol=1e-12)
    assert math.isclose(float(c[1]), 3.75, rel_tol=1e-12)


def test_centre_across_the_seam_and_offsets_agree():
    cells = [[8.5, 0.2], [8.5, 0.8], [8.5, 29.6]]
    t = _targets(cells, [5, 5, 5])
    c = _centre_cells(cells)
    assert abs(float(c[1])) < 0.5 or abs(float(c[1]) - P) < 0.5  # on the seam, not the far side
    mask = t.offset_mask[0, 0]
    assert mask.sum() == 2  # cells (8, 0) and (8, 29)
    owned = mask.nonzero().double() + 0.5
    target = owned + t.offset[0][:, mask].t().double()
    assert torch.allclose(target[:, 0], c[0].expand(2), atol=1e-5)
    assert torch.allclose(torch.remainder(target[:, 1], P), torch.remainder(c[1], P).expand(2), atol=1e-4)
    off_phi = t.offset[0, 1][mask]
    assert ((off_phi >= -P / 2) & (off_phi < P / 2)).all()


def test_offsets_point_to_centre_and_minus_half_elsewhere():
    pts = [[3.2, 4.1], [3.8, 6.9], [5.0, 5.0], [14.0, 20.0], [14.0, 22.0]]
    ids = [1, 1, 1, 2, 2]
    t = _targets(pts, ids)
    centre = {1: _centre_cells(pts[:3]), 2: _centre_cells(pts[3:])}
    for (r, p), i in zip(pts, ids):
        cr, cp = int(r), int(p)
        assert t.offset_mask[0, 0, cr, cp]
        expected = centre[i] - torch.tensor([cr + 0.5, cp + 0.5], dtype=torch.float64)
        assert torch.allclose(t.offset[0, :, cr, cp].double(), expected, atol=1e-5)
    assert t.offset_mask.sum() == 5
    # The official target off the instances is 0 from the min corner: -0.5 from the centre.
    assert (t.offset[0][:, ~t.offset_mask[0, 0]] == -0.5).all()


def test_cell_owned_by_instance_with_most_points_ties_to_lowest_id():
    pts = [[5.1, 5.1], [5.2, 5.2], [5.3, 5.3], [2.0, 2.0], [8.0, 8.0], [8.5, 8.5], [11.2, 11.2], [11.3, 11.3]]
    t = _targets(pts, [1, 2, 2, 1, 2, 2, 9, 4])
    centre2 = _centre_cells([pts[i] for i in (1, 2, 4, 5)])
    assert torch.allclose(t.offset[0, :, 5, 5].double(), centre2 - 5.5, atol=1e-5)
    centre4 = _centre_cells([pts[7]])  # cell (11, 11): ids 9 and 4 tie 1:1 -> id 4
    assert torch.allclose(t.offset[0, :, 11, 11].double(), centre4 - 11.5, atol=1e-5)


def test_foreground_is_the_cells_of_instances():
    # A thing point without an instance (nuScenes: outside every box) is no foreground, as the
    # official processed_inst; stuff points never are.
    t = _targets([[1.5, 1.5], [2.5, 2.5], [3.5, 3.5]], [0, 4, 4], thing=[True, True, False])
    assert t.foreground[0, 0, 2, 2] == 1 and t.foreground.sum() == 1
    assert t.offset_mask.sum() == 1 and t.offset_mask[0, 0, 2, 2]
    assert t.occupied.sum() == 3
    assert torch.equal(t.occupied, bev_occupancy(torch.tensor([[1, 1], [2, 2], [3, 3]]),
                                                 torch.zeros(3, dtype=torch.long), 1, (R, P)))
    assert t.center.dtype == torch.float32 and t.offset.dtype == torch.float32
    assert t.offset_mask.dtype == torch.bool and t.foreground.dtype == torch.float32


def test_same_id_in_two_frames_are_two_instances():
    t = _targets([[4.5, 4.5], [12.5, 20.5]], [7, 7], batch=[0, 1], batch_size=2)
    assert t.center.shape == (2, 1, R, P)
    assert torch.equal(t.center[0], _targets([[4.5, 4.5]], [7]).center[0])
    assert torch.equal(t.center[1], _targets([[12.5, 20.5]], [7]).center[0])
    assert int(t.offset_mask.sum()) == 2
    assert float(t.offset[t.offset_mask.expand(-1, 2, -1, -1)].abs().max()) < 1e-4


def test_more_than_255_instances_with_large_ids():
    gen = torch.Generator().manual_seed(0)
    grid = GridConfig(shape=(40, 40, 1), rho_range=(0.0, 40.0))
    cells = torch.randperm(1600, generator=gen)[:300]
    rp = torch.stack([cells // 40, cells % 40], dim=1)
    c = rp.double() + 0.5
    phi = c[:, 1] * (2 * math.pi / 40) - math.pi
    xy = torch.stack([c[:, 0] * torch.cos(phi), c[:, 0] * torch.sin(phi)], dim=1).float()
    ids = torch.arange(300) * 4099 + 1_000_000
    t = bev_instance_targets(xy, rp, torch.zeros(300, dtype=torch.long), ids, torch.ones(300, dtype=torch.bool),
                             1, grid)
    assert int((t.center == 1.0).sum()) == 300
    assert int(t.offset_mask.sum()) == 300


def test_empty_input_gives_zero_maps():
    e = torch.zeros(0, dtype=torch.long)
    t = bev_instance_targets(torch.zeros(0, 2), torch.zeros(0, 2, dtype=torch.long), e, e, e.bool(), 2, GRID)
    assert t.center.shape == (2, 1, R, P) and t.center.sum() == 0 and not t.offset_mask.any()
    assert t.foreground.sum() == 0


def test_rejects_bad_cells_and_shapes():
    with pytest.raises(ValueError, match="grid_rp"):
        bev_instance_targets(torch.zeros(1, 2), torch.tensor([[R, 0]]), torch.zeros(1).long(),
                             torch.ones(1).long(), torch.ones(1).bool(), 1, GRID)
    with pytest.raises(ValueError, match="batch_index"):
        bev_instance_targets(torch.zeros(1, 2), torch.zeros(1, 2).long(), torch.ones(1).long(),
                             torch.ones(1).long(), torch.ones(1).bool(), 1, GRID)
    with pytest.raises(ValueError, match="is_thing"):
        bev_instance_targets(torch.zeros(2, 2), torch.zeros(2, 2).long(), torch.zeros(2).long(),
                             torch.ones(2).long(), torch.ones(1).bool(), 1, GRID)


def test_cell_coordinates_hand_case():
    rho_phi = torch.tensor([[0.0, -math.pi], [25.0, 0.0], [99.9, math.pi - 1e-6]])
    polar = torch.cat([rho_phi.double(), torch.zeros(3, 1, dtype=torch.float64)], dim=1)
    c = continuous_cells(polar, GridConfig(shape=(480, 360, 32)))[:, :2].float()
    assert torch.allclose(c, torch.tensor([[0.0, 0.0], [120.0, 180.0], [479.52, 360.0]]),
                          atol=1e-3)


def test_instance_beyond_the_rho_range_gets_no_peak_and_no_offsets():
    # Official: a centre outside the grid is skipped (no heatmap, no offsets); its cells are still
    # foreground, as the official processed_inst.
    cells = [[R + 4.0, 3.5], [R + 6.0, 3.5]]
    grid_rp = torch.tensor([[R - 1, 3], [R - 1, 3]])  # clipped into the border cell
    t = bev_instance_targets(_xy(cells).float(), grid_rp, torch.zeros(2, dtype=torch.long),
                             torch.tensor([2, 2]), torch.ones(2, dtype=torch.bool), 1, GRID)
    assert t.center.sum() == 0 and not t.offset_mask.any()
    assert t.foreground[0, 0, R - 1, 3] == 1
