"""Random sparse tensors for tests and benchmarks (explicit generator, no global RNG)."""

from __future__ import annotations

from typing import Sequence

import torch

from lcps_model.nn.sparse.tensor import SparseConvTensor


def random_sparse_tensor(spatial_shape: Sequence[int], batch_size: int, channels: int, density: float,
                         generator: torch.Generator, dtype: torch.dtype = torch.float64,
                         empty_batches: Sequence[int] = (), with_corners: bool = True) -> SparseConvTensor:
    """Unique random sites (row order shuffled) with N(0, 1) features.

    Args:
        spatial_shape: ``(D0, D1, D2)`` cells; batch_size: samples.
        channels: feature width C; density: probability that a cell is active.
        generator: RNG for sites, order and features.
        dtype: feature dtype (float32/float64).
        empty_batches: samples left without any site (exercises empty batch elements).
        with_corners: also activate the 8 grid corners of every non-empty sample (border sites).

    Returns:
        SparseConvTensor with (N, C) features and (N, 4) int32 indices on CPU.
    """
    shape = [int(s) for s in spatial_shape]
    mask = torch.rand((batch_size, *shape), generator=generator) < density
    if with_corners:
        for b in range(batch_size):
            for i in (0, shape[0] - 1):
                for j in (0, shape[1] - 1):
                    for k in (0, shape[2] - 1):
                        mask[b, i, j, k] = True
    for b in empty_batches:
        mask[b] = False
    indices = torch.nonzero(mask).int()
    indices = indices[torch.randperm(indices.shape[0], generator=generator)]
    features = torch.randn((indices.shape[0], channels), generator=generator, dtype=dtype)
    return SparseConvTensor(features, indices, shape, batch_size)
