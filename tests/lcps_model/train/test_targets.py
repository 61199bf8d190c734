"""Tests of lcps_model.train.targets: voxel majority vote and BEV instance targets."""

from __future__ import annotations

import math

import pytest
import torch

from lcps_model.nn.config import GridConfig
from lcps_model.nn.polar_grid import continuous_cells, wrap_phi
from lcps_model.train.targets import (
    bev_instance_targets,
    bev_occupancy,
    voxel_labels,
)

R, P = 20, 30


def _targets(pts, ids, thing=None, batch=None, batch_size=1, grid=(R, P), **kw):
    pts = torch.tensor(pts, dtype=torch.float32)
    ids = torch.tensor(ids, dtype=torch.long)
    thing = torch.ones(len(ids), dtype=torch.bool) if thing is None else torch.tensor(thing)
    batch = torch.zeros(len(ids), dtype=torch.long) if batch is None else torch.tensor(batch)
    return bev_instance_targets(pts, pts.floor().long(), batch, ids, thing, batch_size, grid, **kw)


def test_voxel_labels_majority_ignore_and_ties():
    voxel = torch.tensor([0, 0, 0, 1, 1, 1, 2, 4, 4])
    label = torch.tensor([1, 1, 2, 0, 0, 3, 0, 2, 1])
    out = voxel_labels(voxel, label, num_voxels=5, num_classes=4, ignore_index=0)
    # voxel 1: ignore is the plain majority but does not vote; voxel 3 has no points;
    # voxel 4 ties 1:1 -> smallest class id.
    assert out.tolist() == [1, 3, 0, 0, 1]
    assert out.dtype == torch.int64


def test_voxel_labels_rejects_out_of_range():
    with pytest.raises(ValueError, match="point_labels"):
        voxel_labels(torch.tensor([0]), torch.tensor([5]), 1, 4)
    with pytest.raises(ValueError, match="voxel_of_point"):
        voxel_labels(torch.tensor([3]), torch.tensor([1]), 2, 4)


def test_wrap_phi_negative_and_range():
    d = torch.tensor([-29.0, -16.0, -15.0, 14.9, 15.0, 44.0])
    assert torch.allclose(wrap_phi(d, 30), torch.tensor([1.0, 14.0, -15.0, 14.9, -15.0, 14.0]))


def test_gaussian_peak_one_and_wraps_in_phi():
    t = _targets([[10.5, 0.5]], [3], sigma=5.0)
    heat = t.center[0, 0]
    assert heat[10, 0] == 1.0 and heat.max() == 1.0
    # Cells on either side of the seam are equally far from the centre.
    assert torch.allclose(heat[10, P - 3], heat[10, 3])
    assert torch.isclose(heat[10, P - 1], torch.tensor(math.exp(-1 / 50)))
    assert torch.isclose(heat[12, P - 2], torch.tensor(math.exp(-8 / 50)))


def test_heatmap_is_max_over_instances_of_dense_gaussian():
    sigma = 2.0
    t = _targets([[4.5, 5.5], [9.5, 8.5], [15.2, 27.9]], [1, 2, 9], sigma=sigma, truncate=3.0)
    rr, pp = torch.meshgrid(torch.arange(R), torch.arange(P), indexing="ij")
    ref = torch.zeros(R, P)
    for cr, cp in [(4, 5), (9, 8), (15, 27)]:
        dr, dp = (rr - cr).float(), wrap_phi((pp - cp).float(), P)
        g = torch.exp(-(dr**2 + dp**2) / (2 * sigma**2))
        g[(dr.abs() > 6) | (dp.abs() > 6)] = 0.0  # truncation at 3 sigma per axis
        ref = torch.maximum(ref, g)
    assert torch.allclose(t.center[0, 0], ref, atol=1e-6)


def test_center_uses_circular_mean_across_seam():
    # Arithmetic mean of phi would be ~10.2 (opposite side); circular mean is ~0.2.
    t = _targets([[8.5, 0.2], [8.5, 0.8], [8.5, 29.6]], [5, 5, 5])
    heat = t.center[0, 0]
    assert heat[8, 0] == 1.0
    assert torch.isclose(heat[8, 10], torch.tensor(math.exp(-100 / 50)))
    # Every cell's offset points at the same centre (rho 8.5, phi ~0.2 mod P).
    mask = t.offset_mask[0, 0]
    assert mask.sum() == 2  # cells (8, 0) and (8, 29)
    cells = mask.nonzero().float() + 0.5
    target = cells + t.offset[0][:, mask].t()
    phi = torch.remainder(target[:, 1], P)
    assert torch.allclose(target[:, 0], torch.full((2,), 8.5))
    assert torch.allclose(phi, torch.full((2,), phi[0].item()), atol=1e-5)
    assert abs(phi[0].item() - 0.2) < 0.01
    off_phi = t.offset[0, 1][mask]
    assert ((off_phi >= -P / 2) & (off_phi < P / 2)).all()


def test_offsets_point_to_centre_and_zero_elsewhere():
    pts = [[3.2, 4.1], [3.8, 6.9], [5.0, 5.0], [14.0, 20.0], [14.0, 22.0]]
    t = _targets(pts, [1, 1, 1, 2, 2])
    # Circular and arithmetic phi means agree to ~1e-3 cells for points this close.
    centre = {1: (4.0, 16.0 / 3.0), 2: (14.0, 21.0)}
    for (r, p), i in zip(pts, [1, 1, 1, 2, 2]):
        cr, cp = int(r), int(p)
        assert t.offset_mask[0, 0, cr, cp]
        assert torch.allclose(t.offset[0, :, cr, cp],
                              torch.tensor(centre[i]) - torch.tensor([cr + 0.5, cp + 0.5]),
                              atol=5e-3)
    assert t.offset_mask.sum() == 5
    assert (t.offset[0][:, ~t.offset_mask[0, 0]] == 0).all()


def test_cell_owned_by_instance_with_most_points():
    pts = [[5.1, 5.1], [5.2, 5.2], [5.3, 5.3], [2.0, 2.0], [8.0, 8.0], [8.5, 8.5]]
    t = _targets(pts, [1, 2, 2, 1, 2, 2])
    centre2 = torch.tensor([(5.2 + 5.3 + 8.0 + 8.5) / 4] * 2)
    assert torch.allclose(t.offset[0, :, 5, 5], centre2 - 5.5, atol=5e-3)


def test_foreground_occupied_and_masks():
    t = _targets([[1.5, 1.5], [2.5, 2.5], [3.5, 3.5]], [0, 4, 4], thing=[True, True, False])
    assert t.foreground[0, 0, 1, 1] == 1 and t.foreground[0, 0, 2, 2] == 1
    assert t.foreground[0, 0, 3, 3] == 0 and t.foreground.sum() == 2
    assert t.offset_mask.sum() == 1 and t.offset_mask[0, 0, 2, 2]  # no id / stuff: no offset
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
    assert int(t.offset_mask.sum()) == 2 and float(t.offset.abs().max()) < 1e-4


def test_more_than_255_instances_with_large_ids():
    gen = torch.Generator().manual_seed(0)
    grid = (40, 40)
    cells = torch.randperm(1600, generator=gen)[:300]
    pts = torch.stack([cells // 40, cells % 40], dim=1).float() + 0.5
    ids = torch.arange(300) * 4099 + 1_000_000
    t = bev_instance_targets(pts, pts.floor().long(), torch.zeros(300, dtype=torch.long), ids,
                             torch.ones(300, dtype=torch.bool), 1, grid)
    assert int((t.center == 1.0).sum()) == 300
    assert int(t.offset_mask.sum()) == 300


def test_empty_input_gives_zero_maps():
    e = torch.zeros(0, dtype=torch.long)
    t = bev_instance_targets(torch.zeros(0, 2), torch.zeros(0, 2, dtype=torch.long), e, e,
                             e.bool(), 2, (R, P))
    assert t.center.shape == (2, 1, R, P) and t.center.sum() == 0 and not t.offset_mask.any()


def test_rejects_bad_cells_and_shapes():
    with pytest.raises(ValueError, match="grid_rp"):
        bev_instance_targets(torch.zeros(1, 2), torch.tensor([[R, 0]]), torch.zeros(1).long(),
                             torch.ones(1).long(), torch.ones(1).bool(), 1, (R, P))
    with pytest.raises(ValueError, match="batch_index"):
        bev_instance_targets(torch.zeros(1, 2), torch.zeros(1, 2).long(), torch.ones(1).long(),
                             torch.ones(1).long(), torch.ones(1).bool(), 1, (R, P))
    with pytest.raises(ValueError, match="is_thing"):
        bev_instance_targets(torch.zeros(2, 2), torch.zeros(2, 2).long(), torch.zeros(2).long(),
                             torch.ones(2).long(), torch.ones(1).bool(), 1, (R, P))


def test_cell_coordinates_hand_case():
    rho_phi = torch.tensor([[0.0, -math.pi], [25.0, 0.0], [99.9, math.pi - 1e-6]])
    polar = torch.cat([rho_phi.double(), torch.zeros(3, 1, dtype=torch.float64)], dim=1)
    c = continuous_cells(polar, GridConfig(shape=(480, 360, 32)))[:, :2].float()
    assert torch.allclose(c, torch.tensor([[0.0, 0.0], [120.0, 180.0], [479.52, 360.0]]),
                          atol=1e-3)


def test_points_beyond_rho_range_keep_centre_inside_grid():
    pts = torch.tensor([[R + 4.0, 3.5], [R + 6.0, 3.5]])
    grid_rp = torch.tensor([[R - 1, 3], [R - 1, 3]])  # clipped into the border cell
    t = bev_instance_targets(pts, grid_rp, torch.zeros(2, dtype=torch.long),
                             torch.tensor([2, 2]), torch.ones(2, dtype=torch.bool), 1, (R, P))
    assert t.center[0, 0, R - 1, 3] == 1.0
    assert 0.0 <= float(t.offset[0, 0, R - 1, 3]) < 0.5
