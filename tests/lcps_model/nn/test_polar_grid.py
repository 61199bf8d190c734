"""Hand-computed cases of the polar-cell arithmetic (lcps_model.nn.polar_grid)."""

from __future__ import annotations

import math

import torch

from lcps_model.nn.config import GridConfig
from lcps_model.nn.polar_grid import cell_centres, cell_index, to_polar

GRID = GridConfig(shape=(10, 4, 2), rho_range=(0.0, 10.0), phi_range=(-math.pi, math.pi), z_range=(-1.0, 1.0))


def test_to_polar_hand_case():
    polar = to_polar(torch.tensor([[3.0, 4.0, 0.5], [0.0, -2.0, -1.0]]))
    assert polar.dtype == torch.float64
    assert torch.allclose(polar, torch.tensor([[5.0, math.atan2(4, 3), 0.5], [2.0, -math.pi / 2, -1.0]],
                                              dtype=torch.float64))


def test_cells_clip_into_the_border_and_centres_sit_mid_cell():
    # rho 5.5 -> cell 5; phi 0.1 -> cell 2 (edges at -pi, -pi/2, 0, pi/2); z 0.5 -> cell 1;
    # rho 1e6, z -7 clip into cells 9 and 0.
    polar = torch.tensor([[5.5, 0.1, 0.5], [1e6, -math.pi, -7.0]], dtype=torch.float64)
    index = cell_index(polar, GRID)
    assert index.tolist() == [[5, 2, 1], [9, 0, 0]]
    assert torch.allclose(cell_centres(index[:1], GRID), torch.tensor([[5.5, math.pi / 4, 0.5]], dtype=torch.float64))
