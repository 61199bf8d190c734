"""Tests of panoptic post-processing: NMS with phi wrap, grouping across the seam, voting."""

from __future__ import annotations

import math

import pytest
import torch

from lcps_model.infer.postprocess import find_centers, group_instances, panoptic_from_predictions
from lcps_model.nn.config import GridConfig
from lcps_model.train.targets import bev_instance_targets

R, P = 16, 30


def _rows(t: torch.Tensor) -> set[tuple[int, int]]:
    return {tuple(x) for x in t.tolist()}


def test_nms_wraps_in_phi_but_not_in_rho():
    heat = torch.zeros(R, P)
    heat[5, 0] = 0.9
    heat[5, P - 1] = 0.5   # one cell away across the seam: suppressed
    heat[5, P - 3] = 0.8   # three cells away across the seam: outside the 5x5 window, kept
    heat[0, 10] = 0.9
    heat[R - 1, 10] = 0.6  # rho does not wrap: kept
    heat[9, 20] = 0.1      # not above the threshold
    heat[9, 24] = 0.11
    centers = find_centers(heat, threshold=0.1, kernel=5)
    assert centers.dtype == torch.int64 and centers.shape[1] == 2
    assert _rows(centers) == {(5, 0), (5, P - 3), (0, 10), (R - 1, 10), (9, 24)}
    scores = heat[centers[:, 0], centers[:, 1]]
    assert (scores[:-1] >= scores[1:]).all()


def test_nms_suppresses_seam_neighbour_from_either_side():
    heat = torch.zeros(R, P)
    heat[7, P - 1] = 0.9
    heat[7, 1] = 0.4
    assert _rows(find_centers(heat)) == {(7, P - 1)}


def test_top_k_keeps_exactly_k_highest():
    gen = torch.Generator().manual_seed(0)
    heat = torch.zeros(30, 60)
    rr, pp = torch.meshgrid(torch.arange(0, 30, 3), torch.arange(0, 60, 3), indexing="ij")
    scores = 0.2 + 0.7 * torch.randperm(200, generator=gen).float() / 200
    heat[rr.reshape(-1), pp.reshape(-1)] = scores
    centers = find_centers(heat, kernel=3, top_k=100)
    assert centers.shape == (100, 2)
    kept = heat[centers[:, 0], centers[:, 1]]
    assert torch.equal(kept, torch.sort(scores, descending=True).values[:100])
    assert find_centers(heat, kernel=3, top_k=500).shape == (200, 2)


def test_find_centers_rejects_even_kernel():
    with pytest.raises(ValueError, match="kernel"):
        find_centers(torch.zeros(4, 4), kernel=4)


def test_grouping_across_seam_with_negative_offsets():
    centers = torch.tensor([[5, 27], [5, 3], [5, 15]])
    cells = torch.tensor([[5.0, 1.0], [5.0, 28.0], [5.0, 14.0], [5.0, 16.0]])
    offsets = torch.tensor([
        [0.0, -2.0],   # lands on phi -1 == 29: 2 cells from centre 27, 4 from centre 3
        [0.0, 4.5],    # lands on 32.5 == 2.5: 0.5 from centre 3
        [0.0, -15.0],  # lands on -1 == 29: centre 27
        [0.0, 0.0],
    ])
    ids = group_instances(centers, cells, offsets, P)
    assert ids.tolist() == [1, 2, 1, 3]
    assert ids.dtype == torch.int64


def test_grouping_uses_rho_and_handles_no_centres():
    centers = torch.tensor([[2, 10], [12, 10]])
    ids = group_instances(centers, torch.tensor([[6.0, 10.0]]), torch.tensor([[4.5, 0.0]]), P)
    assert ids.tolist() == [2]
    none = group_instances(torch.zeros(0, 2, dtype=torch.long), torch.zeros(3, 2),
                           torch.zeros(3, 2), P)
    assert none.tolist() == [0, 0, 0]


def _frame():
    """Two cars spanning the seam / mid-grid, one stray thing point, stuff points."""
    grid = torch.tensor([[4, 29], [4, 0], [4, 1], [4, 0],   # instance A across the seam
                         [10, 12], [10, 13], [11, 12],       # instance B
                         [14, 20],                           # stray thing point, no centre near
                         [1, 5], [2, 25]])                   # stuff
    sem = torch.tensor([1, 1, 2, 1, 3, 3, 3, 1, 11, 12])
    heat = torch.zeros(R, P)
    heat[4, 0] = 0.95
    heat[10, 12] = 0.8
    heat[0, 8] = 0.3  # a centre that receives no cell
    offset = torch.zeros(2, R, P)
    offset[1, 4, 29] = 1.0
    offset[1, 4, 1] = -1.0
    offset[1, 10, 13] = -1.0
    offset[0, 11, 12] = -1.0
    offset[:, 14, 20] = torch.tensor([-4.0, -8.0])  # lands on (10, 12): joins B
    return sem, grid, heat, offset


def test_panoptic_majority_vote_ids_and_stuff():
    sem, grid, heat, offset = _frame()
    out_sem, inst = panoptic_from_predictions(sem, grid, heat, offset, thing_classes=range(1, 11))
    assert inst.tolist() == [1, 1, 1, 1, 2, 2, 2, 2, 0, 0]
    # A votes 1,1,2,1 -> car 1 for all; B votes 3,3,3,1 -> 3 for all.
    assert out_sem.tolist() == [1, 1, 1, 1, 3, 3, 3, 3, 11, 12]
    assert out_sem.dtype == torch.int64 and inst.dtype == torch.int64


def test_fog_mask_and_missing_centre_make_things_void():
    sem, grid, heat, offset = _frame()
    fg = torch.ones(R, P, dtype=torch.bool)
    fg[14, 20] = False
    fg[10, 13] = False
    out_sem, inst = panoptic_from_predictions(sem, grid, heat, offset, [1, 2, 3], fg_mask_bev=fg)
    assert inst.tolist() == [1, 1, 1, 1, 2, 0, 2, 0, 0, 0]
    assert out_sem.tolist() == [1, 1, 1, 1, 3, 0, 3, 0, 11, 12]
    no_centres = panoptic_from_predictions(sem, grid, torch.zeros(R, P), offset, [1, 2, 3])
    assert no_centres[1].tolist() == [0] * 10
    assert no_centres[0].tolist() == [0] * 8 + [11, 12]


def test_round_trip_from_ground_truth_targets():
    gen = torch.Generator().manual_seed(5)
    centres = torch.tensor([[3.5, 0.2], [8.0, 10.0], [12.5, 20.0]])
    pts = torch.cat([c + torch.rand(12, 2, generator=gen) * 3 - 1.5 for c in centres])
    pts[:, 1] = torch.remainder(pts[:, 1], P)
    ids = torch.arange(3).repeat_interleave(12) * 1000 + 300
    grid_rp = pts.floor().long()
    grid = GridConfig(shape=(R, P, 1), rho_range=(0.0, float(R)))
    phi = pts[:, 1].double() * (2 * math.pi / P) - math.pi
    xy = torch.stack([pts[:, 0].double() * torch.cos(phi), pts[:, 0].double() * torch.sin(phi)], dim=1).float()
    t = bev_instance_targets(xy, grid_rp, torch.zeros(36, dtype=torch.long), ids,
                             torch.ones(36, dtype=torch.bool), 1, grid)
    sem = torch.full((36,), 4)
    out_sem, inst = panoptic_from_predictions(sem, grid_rp, t.center[0, 0], t.offset[0], [4])
    assert torch.equal(out_sem, sem)
    assert set(inst.tolist()) == {1, 2, 3}
    for i in range(3):  # same partition as the ground truth
        assert len(set(inst[ids == ids[12 * i]].tolist())) == 1


def test_rejects_bad_shapes():
    sem, grid, heat, offset = _frame()
    with pytest.raises(ValueError, match="offset"):
        panoptic_from_predictions(sem, grid, heat, offset[:1], [1])
    with pytest.raises(ValueError, match="point_grid_rp"):
        panoptic_from_predictions(sem, grid + torch.tensor([R, 0]), heat, offset, [1])
