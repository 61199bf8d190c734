"""Integer voxel keys and site lookup for the pure-torch sparse convolution backend.

A site ``(b, i, j, k)`` of a grid with spatial shape ``(D0, D1, D2)`` is encoded as the single int64
key ``((b * D0 + i) * D1 + j) * D2 + k``, so neighbour search is arithmetic on one integer column
instead of row-wise comparisons. Lookup uses a dense int32 table when the grid (batch included) has at
most ``DENSE_TABLE_MAX_CELLS`` cells, else sort + searchsorted (O(N log N), no grid-sized memory).
"""

from __future__ import annotations

from typing import Sequence

import torch

# 64 Mi cells -> a 256 MB int32 table at most; a full 480 x 360 x 32 grid is 5.5 M cells per sample.
DENSE_TABLE_MAX_CELLS = 1 << 26


def grid_cells(spatial_shape: Sequence[int], batch_size: int) -> int:
    """Number of cells of a batched grid: ``batch_size * D0 * D1 * D2`` (python int)."""
    total = int(batch_size)
    for d in spatial_shape:
        total *= int(d)
    return total


def encode_keys(coords: torch.Tensor, spatial_shape: Sequence[int]) -> torch.Tensor:
    """Encode sites as int64 keys.

    Args:
        coords: (N, 4) integer tensor ``[batch, i, j, k]``, all inside the grid (not checked here).
        spatial_shape: ``(D0, D1, D2)`` cells.

    Returns:
        (N,) int64 keys ``((b * D0 + i) * D1 + j) * D2 + k`` on ``coords.device``.
    """
    c = coords.long()
    d0, d1, d2 = (int(s) for s in spatial_shape)
    return ((c[:, 0] * d0 + c[:, 1]) * d1 + c[:, 2]) * d2 + c[:, 3]


def decode_keys(keys: torch.Tensor, spatial_shape: Sequence[int]) -> torch.Tensor:
    """Inverse of :func:`encode_keys`: (M,) int64 keys -> (M, 4) int32 ``[batch, i, j, k]``."""
    d0, d1, d2 = (int(s) for s in spatial_shape)
    k = keys % d2
    rest = keys // d2
    j = rest % d1
    rest = rest // d1
    i = rest % d0
    b = rest // d0
    return torch.stack((b, i, j, k), dim=1).to(torch.int32)


class SiteLookup:
    """Maps int64 site keys to row numbers of the sites that were registered.

    Built once per rulebook; ``find`` answers many queries (one per kernel offset). Keys must be
    unique: a duplicated site would make submanifold outputs ambiguous, so it raises ``ValueError``.
    """

    def __init__(self, keys: torch.Tensor, total_cells: int, dense_max_cells: int = DENSE_TABLE_MAX_CELLS):
        """Args:
        keys: (N,) int64 keys in ``[0, total_cells)``.
        total_cells: number of cells of the batched grid (``grid_cells``).
        dense_max_cells: largest grid that gets a dense table; larger grids use sorted keys.
        """
        n = keys.shape[0]
        self.n = n
        self.dense = total_cells <= dense_max_cells
        rows = torch.arange(n, device=keys.device)
        if self.dense:
            # One extra slot at the end stays -1: out-of-grid queries are pointed there.
            self.sentinel = total_cells
            self.table = torch.full((total_cells + 1,), -1, dtype=torch.int32, device=keys.device)
            self.table[keys] = rows.to(torch.int32)
            n_dup = int((self.table[keys].long() != rows).sum())
        else:
            self.sentinel = -1
            self.sorted_keys, self.order = torch.sort(keys)
            n_dup = int((self.sorted_keys[1:] == self.sorted_keys[:-1]).sum()) if n > 1 else 0
        if n_dup:
            raise ValueError(
                f"sparse tensor indices contain {n_dup} duplicated site(s) (same [batch, i, j, k] in "
                "several rows); expected unique sites: pool points into voxels (torch.unique on the "
                "voxel key) before building the SparseConvTensor"
            )

    def find(self, query: torch.Tensor) -> torch.Tensor:
        """Row of each queried key, or -1 when absent.

        Args:
            query: (Q,) int64 keys; entries equal to ``self.sentinel`` mean "outside the grid".

        Returns:
            (Q,) int64 row numbers into the registered keys, -1 where the key is not registered.
        """
        if self.dense:
            return self.table[query].long()
        if self.n == 0:
            return torch.full_like(query, -1)
        pos = torch.searchsorted(self.sorted_keys, query).clamp_(max=self.n - 1)
        hit = self.sorted_keys[pos] == query
        return torch.where(hit, self.order[pos], torch.full_like(pos, -1))
