"""neighbor_table against a brute-force search, hand cases at the borders, and input errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lcps_model.nn.fusion import CENTER_SLOT, neighbor_offsets, neighbor_table


def brute_force_table(query: np.ndarray, keys: np.ndarray, grid_shape: tuple[int, int, int]) -> np.ndarray:
    """Loop over queries, offsets and keys (the definition, no hashing)."""
    r_cells, p_cells, z_cells = grid_shape
    out = np.full((len(query), 27), -1, dtype=np.int64)
    for i, (b, r, p, z) in enumerate(query):
        seen = set()
        for s, (dr, dp, dz) in enumerate(neighbor_offsets().tolist()):
            rr, pp, zz = r + dr, (p + dp) % p_cells, z + dz
            if not (0 <= rr < r_cells and 0 <= zz < z_cells):
                continue
            cell = (b, rr, pp, zz)
            # With P < 3 a wrapped phi offset repeats a cell; the smaller |dp| keeps it.
            if (dp == 1 and p_cells < 3) or (dp == -1 and p_cells < 2):
                continue
            assert cell not in seen
            seen.add(cell)
            for j, key in enumerate(keys):
                if tuple(key) == cell:
                    out[i, s] = j
    return out


def random_sparse(rng: np.random.Generator, n: int, grid_shape, batches: int) -> np.ndarray:
    """(n', 4) unique cells, biased to the borders (r = 0 / R-1, p = 0 / P-1, z = 0 / Z-1)."""
    r_cells, p_cells, z_cells = grid_shape
    def axis(size: int) -> np.ndarray:
        return rng.choice(np.array([0, 1, size - 2, size - 1, *range(size)]) % size, n)

    cells = np.stack([rng.integers(0, batches, n), axis(r_cells), axis(p_cells), axis(z_cells)], axis=1)
    cells = np.unique(cells, axis=0)
    return cells[rng.permutation(len(cells))]


def test_offsets_order():
    off = neighbor_offsets()
    assert off.shape == (27, 3) and off.dtype == torch.int64
    assert off[CENTER_SLOT].tolist() == [0, 0, 0]
    for s, (dr, dp, dz) in enumerate(off.tolist()):
        assert s == (dr + 1) * 9 + (dp + 1) * 3 + (dz + 1)


@pytest.mark.parametrize("grid_shape", [(5, 7, 4), (3, 2, 3), (4, 1, 2)])
def test_matches_brute_force(grid_shape):
    rng = np.random.default_rng(3)
    keys = random_sparse(rng, 60, grid_shape, batches=3)
    query = random_sparse(rng, 50, grid_shape, batches=3)
    # Queries also at every key (overlapping coordinates across batches come from random_sparse).
    query = np.concatenate([query, keys[:10]])
    got = neighbor_table(torch.from_numpy(query), torch.from_numpy(keys), grid_shape)
    assert got.dtype == torch.int64 and got.shape == (len(query), 27)
    np.testing.assert_array_equal(got.numpy(), brute_force_table(query, keys, grid_shape))
    assert (got.numpy() >= 0).sum() > 0.1 * got.numel()  # the case actually finds neighbours


def test_phi_wraps_rho_and_z_do_not():
    grid = (4, 6, 3)
    # Keys at the far side of each axis from the query (0, 0, 0, 0).
    keys = torch.tensor([[0, 0, 5, 0],   # phi seam: p - 1 wraps to 5 -> neighbour (dp = -1)
                         [0, 3, 0, 0],   # rho R-1: r - 1 = -1 must NOT wrap to 3
                         [0, 0, 0, 2],   # z Z-1: z - 1 = -1 must NOT wrap to 2
                         [1, 0, 0, 0],   # same cell, other batch sample: never a neighbour
                         [0, 1, 1, 1]])  # an ordinary diagonal neighbour
    query = torch.tensor([[0, 0, 0, 0]])
    row = neighbor_table(query, keys, grid)[0]
    expected = torch.full((27,), -1, dtype=torch.int64)
    expected[(0 + 1) * 9 + (-1 + 1) * 3 + (0 + 1)] = 0
    expected[(1 + 1) * 9 + (1 + 1) * 3 + (1 + 1)] = 4
    assert torch.equal(row, expected)


def test_batch_of_query_selects_sample():
    keys = torch.tensor([[0, 2, 2, 2], [1, 2, 2, 2]])
    query = torch.tensor([[1, 2, 2, 1], [0, 2, 2, 1], [2, 2, 2, 1]])
    table = neighbor_table(query, keys, (5, 5, 5))
    slot = (0 + 1) * 9 + (0 + 1) * 3 + (1 + 1)  # dz = +1
    assert table[:, slot].tolist() == [1, 0, -1]
    assert (table >= 0).sum() == 2


def test_empty_inputs():
    empty = torch.zeros((0, 4), dtype=torch.int64)
    some = torch.tensor([[0, 1, 1, 1]])
    assert neighbor_table(empty, some, (3, 3, 3)).shape == (0, 27)
    assert (neighbor_table(some, empty, (3, 3, 3)) == -1).all()


@pytest.mark.parametrize(
    "query, keys, grid, match",
    [
        (torch.tensor([[0, 3, 0, 0]]), torch.tensor([[0, 0, 0, 0]]), (3, 3, 3), r"column 1 \(r\)"),
        (torch.tensor([[0, 0, 0, 0]]), torch.tensor([[0, 0, 0, 0], [0, 0, 0, 0]]), (3, 3, 3), "duplicated"),
        (torch.tensor([[0, 0, 0]]), torch.tensor([[0, 0, 0, 0]]), (3, 3, 3), r"\(N, 4\)"),
        (torch.tensor([[0.0, 0, 0, 0]]), torch.tensor([[0, 0, 0, 0]]), (3, 3, 3), "integer"),
        (torch.tensor([[-1, 0, 0, 0]]), torch.tensor([[0, 0, 0, 0]]), (3, 3, 3), "negative batch"),
        (torch.tensor([[0, 0, 0, 0]]), torch.tensor([[0, 0, 0, 0]]), (3, 0, 3), "grid_shape"),
    ],
)
def test_bad_input_raises(query, keys, grid, match):
    with pytest.raises(ValueError, match=match):
        neighbor_table(query, keys, grid)
