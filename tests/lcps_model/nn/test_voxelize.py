"""Cylindrical voxelisation: hand-computed cells, clipping, phi borders, features, voxel keys."""

import math

import pytest
import torch

from lcps_model.nn.config import GridConfig
from lcps_model.nn.voxelize import POINT_FEATURE_DIM, cylindrical_voxelize

# 10 rho cells of 1 m over [0, 10], 4 phi cells of 90 degrees, 2 z cells of 1 m over [-1, 1].
GRID = GridConfig(shape=(10, 4, 2), rho_range=(0.0, 10.0), phi_range=(-math.pi, math.pi), z_range=(-1.0, 1.0))


def _vox(xyz, intensity=None, batch=None, grid=GRID):
    xyz = torch.tensor(xyz, dtype=torch.float32)
    n = xyz.shape[0]
    intensity = torch.zeros(n) if intensity is None else torch.tensor(intensity, dtype=torch.float32)
    batch = torch.zeros(n, dtype=torch.int64) if batch is None else torch.tensor(batch, dtype=torch.int64)
    return cylindrical_voxelize(xyz, intensity, batch, grid)


def test_known_cells():
    # (x, y, z) -> rho, phi, z -> cell.
    pts = [
        [2.5, 0.0, 0.5],     # rho 2.5, phi 0 (boundary of cells 1|2 -> 2), z 0.5 -> [2, 2, 1]
        [-0.5, 3.5, -0.5],   # rho 3.536, phi 1.713 -> cell 3, z -0.5 -> [3, 3, 0]
        [-1.0, -1.0, 0.0],   # rho 1.414, phi -3pi/4 -> cell 0, z 0 -> [1, 0, 1]
        [0.5, -4.0, 0.99],   # rho 4.03, phi -1.446 -> cell 1 -> [4, 1, 1]
    ]
    v = _vox(pts)
    assert v.grid_index.dtype == torch.int64
    assert v.grid_index.tolist() == [[2, 2, 1], [3, 3, 0], [1, 0, 1], [4, 1, 1]]


def test_clipping_into_border_cells():
    pts = [
        [50.0, 0.0, 0.0],    # rho beyond 10 m -> last rho cell
        [1.0, 0.0, 7.0],     # z above 1 m -> top z cell
        [1.0, 0.0, -9.0],    # z below -1 m -> bottom z cell
        [10.0, 0.0, 1.0],    # exactly on the max bounds -> last cells
        [0.0, 0.0, -1.0],    # origin, rho 0, exactly on the min z bound
    ]
    v = _vox(pts)
    assert v.grid_index.tolist() == [[9, 2, 1], [1, 2, 1], [1, 2, 0], [9, 2, 1], [0, 2, 0]]


def test_phi_borders():
    below_pi = math.pi - 1e-6
    pts = [
        [-1.0, -0.0, 0.0],                                   # atan2(-0, -1) = -pi -> first phi cell
        [math.cos(below_pi), math.sin(below_pi), 0.0],       # just below pi -> last phi cell
        [-1.0, 0.0, 0.0],                                    # atan2(+0, -1) = +pi -> clipped into last
        [0.0, -1.0, 0.0],                                    # -pi/2: boundary of cells 0|1 -> 1
    ]
    v = _vox(pts)
    assert v.grid_index[:, 1].tolist() == [0, 3, 3, 1]


def test_point_features_hand_computed():
    v = _vox([[-0.5, 3.5, -0.5]], intensity=[0.25])
    f = v.point_features
    assert f.shape == (1, POINT_FEATURE_DIM) and f.dtype == torch.float32
    rho, phi = math.hypot(-0.5, 3.5), math.atan2(3.5, -0.5)
    # cell [3, 3, 0]: centre rho 3.5 m, phi -pi + 3.5 * pi/2 = 3pi/4, z -0.5 m.
    expected = [rho - 3.5, phi - 3 * math.pi / 4, -0.5 - (-0.5), rho, phi, -0.5, -0.5, 3.5, 0.25]
    torch.testing.assert_close(f[0], torch.tensor(expected), atol=1e-6, rtol=0)


def test_relative_features_stay_inside_cell_for_inliers():
    g = torch.Generator().manual_seed(0)
    xyz = (torch.rand(2000, 3, generator=g) * 2 - 1) * torch.tensor([7.0, 7.0, 0.99])
    v = cylindrical_voxelize(xyz, torch.rand(2000, generator=g), torch.zeros(2000, dtype=torch.int64), GRID)
    half = torch.tensor(GRID.cell_size, dtype=torch.float32) / 2
    assert bool((v.point_features[:, :3].abs() <= half + 1e-5).all())
    assert bool(torch.isfinite(v.point_features).all())


def test_voxel_keys_inverse_and_indices():
    pts = [[2.5, 0.0, 0.5], [2.6, 0.01, 0.6], [-0.5, 3.5, -0.5], [2.5, 0.0, 0.5]]
    v = _vox(pts, batch=[0, 0, 0, 1])
    # points 0 and 1 share cell [2, 2, 1] of frame 0; point 3 is the same cell in frame 1.
    assert v.num_voxels == 3
    assert v.voxel_keys.dtype == torch.int64 and v.point_voxel.dtype == torch.int64
    assert v.voxel_indices.dtype == torch.int32
    assert v.voxel_indices.tolist() == [[0, 2, 2, 1], [0, 3, 3, 0], [1, 2, 2, 1]]
    assert v.point_voxel.tolist() == [0, 0, 1, 2]
    # the key is ((b * R + r) * P + p) * Z + z
    assert v.voxel_keys.tolist() == [(2 * 4 + 2) * 2 + 1, (3 * 4 + 3) * 2 + 0, ((10 + 2) * 4 + 2) * 2 + 1]
    cell = torch.cat((torch.tensor([0, 0, 0, 1])[:, None], v.grid_index), dim=1)
    assert torch.equal(v.voxel_indices[v.point_voxel].long(), cell)


def test_inputs_not_modified():
    xyz = torch.tensor([[50.0, 1.0, 9.0]])
    before = xyz.clone()
    cylindrical_voxelize(xyz, torch.ones(1), torch.zeros(1, dtype=torch.int64), GRID)
    assert torch.equal(xyz, before)


@pytest.mark.parametrize("kwargs, match", [
    (dict(xyz=torch.zeros(3, 2)), "xyz must be"),
    (dict(xyz=torch.zeros(3, 3, dtype=torch.float64)), "xyz must be"),
    (dict(intensity=torch.zeros(2)), "intensity must be"),
    (dict(batch_index=torch.zeros(3, dtype=torch.int32)), "batch_index must be"),
    (dict(batch_index=torch.tensor([0, -1, 0])), ">= 0"),
    (dict(xyz=torch.tensor([[0.0, 0.0, float("nan")]] * 3)), "non-finite"),
])
def test_bad_input_raises(kwargs, match):
    args = dict(xyz=torch.zeros(3, 3), intensity=torch.zeros(3), batch_index=torch.zeros(3, dtype=torch.int64))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        cylindrical_voxelize(args["xyz"], args["intensity"], args["batch_index"], GRID)


def test_far_points_clip_without_overflow():
    v = _vox([[1e30, 0.0, -1e30], [-1e30, -1e-30, 1e30]])
    assert v.grid_index.tolist() == [[9, 2, 0], [9, 0, 1]]
