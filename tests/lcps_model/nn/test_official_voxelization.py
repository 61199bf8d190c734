"""The official arithmetic (``GridConfig.arithmetic="official"``, the ``-official`` presets) gives the
official loader's voxels and point features on the fixture's frames (``LCPS_OFFICIAL_FIXTURE``):
``training/train_case_*.npz`` on the official 480 x 360 x 32 grids, ``case_*.npz`` on the fixture grid."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from lcps_model.nn.config import model_preset
from lcps_model.nn.voxelize import cylindrical_voxelize

from ..official_fixture import fixture_dir, fixture_grid, load_case

TRAINING_CASES = {"nuscenes": ("train_case_nuscenes.npz", "nuscenes-official"),
                  "kitti": ("train_case_kitti.npz", "semantickitti-official")}
PHI_COLUMNS = [1, 4]  # phi - phi_c and phi: float32 atan2 may differ by one step between math libraries


def _voxelize(xyz: np.ndarray, intensity: np.ndarray | None, grid) -> object:
    xyz_t = torch.from_numpy(np.ascontiguousarray(xyz))
    n = xyz_t.shape[0]
    value = torch.zeros(n) if intensity is None else torch.from_numpy(intensity)
    return cylindrical_voxelize(xyz_t, value, torch.zeros(n, dtype=torch.int64), grid)


@pytest.mark.parametrize("case", sorted(TRAINING_CASES))
def test_official_presets_give_the_official_voxel_of_every_training_point(case):
    name, preset = TRAINING_CASES[case]
    path = fixture_dir() / "training" / name
    if not path.is_file():
        pytest.skip(f"{path} not found (the fixture's training cases)")
    with np.load(path) as npz:
        xyz, official = npz["xyz"], npz["point_grid_index"]
    voxels = _voxelize(xyz, None, model_preset(preset).grid)
    ours = voxels.grid_index.numpy()
    wrong = np.flatnonzero((ours != official).any(axis=1))
    assert wrong.size == 0, (f"{case}: {wrong.size} of {len(xyz)} points in another cell than the official one, "
                             f"first point {wrong[:1].tolist()}: ours {ours[wrong[:1]].tolist()}, official "
                             f"{official[wrong[:1]].tolist()}")


@pytest.mark.parametrize("case", ["nuscenes", "kitti"])
def test_official_arithmetic_gives_the_official_voxels_and_point_features(case):
    a = load_case(case)
    grid = dataclasses.replace(fixture_grid(a), arithmetic="official")
    voxels = _voxelize(a["xyz"], a["intensity"], grid)
    assert np.array_equal(voxels.grid_index.numpy(), a["point_grid_index"])
    assert np.array_equal(voxels.voxel_indices.numpy(), a["voxel_coords"])
    assert np.array_equal(voxels.point_voxel.numpy(), a["point_to_voxel"])
    ours, official = voxels.point_features.numpy(), a["point_features_9d"]
    exact = [c for c in range(official.shape[1]) if c not in PHI_COLUMNS]
    assert np.array_equal(ours[:, exact], official[:, exact])
    step = float(np.spacing(np.float32(np.pi)))  # one float32 step of phi near +-pi
    assert float(np.abs(ours[:, PHI_COLUMNS] - official[:, PHI_COLUMNS]).max()) <= step
