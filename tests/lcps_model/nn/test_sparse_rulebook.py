"""Rulebook site and pair counts against spconv's rules (counted on dense grids), and rulebook reuse."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from lcps_model.nn.sparse import SparseConv3d, SparseConvTensor, SparseInverseConv3d, SubMConv3d
from lcps_model.nn.sparse.rulebook import _kernel_offsets, build_conv_rulebook, build_subm_rulebook
from lcps_model.nn.sparse.synthetic import random_sparse_tensor

SHAPE = (9, 7, 6)


def _tensor(seed: int, density: float = 0.3) -> SparseConvTensor:
    gen = torch.Generator().manual_seed(seed)
    return random_sparse_tensor(SHAPE, 2, 2, density, gen, dtype=torch.float64, empty_batches=(1,))


def _occupancy(x: SparseConvTensor) -> torch.Tensor:
    occ = torch.zeros((x.batch_size, 1, *x.spatial_shape), dtype=torch.float64)
    b, i, j, k = x.indices.long().unbind(1)
    occ[b, 0, i, j, k] = 1.0
    return occ


def _one_hot(kernel, offset) -> torch.Tensor:
    w = torch.zeros((1, 1, *kernel), dtype=torch.float64)
    w[(0, 0, *offset)] = 1.0
    return w


@pytest.mark.parametrize("kernel,dilation", [((3, 3, 3), (1, 1, 1)), ((1, 3, 3), (1, 1, 1)),
                                             ((3, 1, 3), (1, 1, 1)), ((3, 1, 1), (1, 1, 1)),
                                             ((3, 3, 3), (2, 1, 2))])
def test_subm_pairs_per_offset_follow_spconv_rule(kernel, dilation):
    # spconv: offset k pairs every active output site o with the active input o + (k - centre) * d.
    x = _tensor(1)
    occ = _occupancy(x)
    rb = build_subm_rulebook(x.indices, SHAPE, 2, kernel, dilation)
    padding = tuple(d * (k // 2) for k, d in zip(kernel, dilation))
    expected = tuple(int((occ * F.conv3d(occ, _one_hot(kernel, off), padding=padding, dilation=dilation)).sum())
                     for off in _kernel_offsets(kernel))
    assert rb.pairs_per_offset == expected
    assert rb.pairs_per_offset[rb.center] == x.indices.shape[0] and rb.counts[rb.center] == 0
    assert len(rb.in_idx) == sum(expected) - x.indices.shape[0]


@pytest.mark.parametrize("kernel,stride,padding", [((3, 3, 3), (2, 2, 2), (1, 1, 1)),
                                                   ((3, 3, 3), (2, 2, 1), (1, 1, 1)),
                                                   ((2, 2, 2), (2, 2, 2), (0, 0, 0))])
def test_strided_sites_and_pairs_follow_spconv_rule(kernel, stride, padding):
    # spconv: output o exists iff some active input i = o * s - p + k; one pair per such (o, k).
    x = _tensor(2)
    occ = _occupancy(x)
    rb = build_conv_rulebook(x.indices, SHAPE, 2, kernel, stride, padding, (1, 1, 1))
    touched = F.conv3d(occ, torch.ones((1, 1, *kernel), dtype=torch.float64), stride=stride, padding=padding)
    assert rb.out_indices.shape[0] == int((touched > 0).sum())
    expected = tuple(int(F.conv3d(occ, _one_hot(kernel, off), stride=stride, padding=padding).sum())
                     for off in _kernel_offsets(kernel))
    assert rb.pairs_per_offset == expected == rb.counts
    # Inverse conv: the same pairs, swapped.
    assert rb.transposed().pairs_per_offset == expected


def test_hand_counted_pairs_of_a_line_of_three_sites():
    # Sites at k = 0, 1, 2 of one (i, j) column; kernel (1, 1, 3): offsets -1 / 0 / +1 in k.
    idx = torch.tensor([[0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 2]], dtype=torch.int32)
    rb = build_subm_rulebook(idx, (1, 1, 4), 1, (1, 1, 3), (1, 1, 1))
    assert rb.pairs_per_offset == (2, 3, 2)
    down = build_conv_rulebook(idx, (1, 1, 4), 1, (1, 1, 3), (1, 1, 2), (0, 0, 1), (1, 1, 1))
    # Outputs o = 0, 1 (grid 1 x 1 x 2): o=0 reads k-1..k+1 = -1, 0, 1; o=1 reads 1, 2, 3.
    assert down.out_indices.tolist() == [[0, 0, 0, 0], [0, 0, 0, 1]] and down.pairs_per_offset == (1, 2, 1)


def test_restricted_rulebook_equals_fresh_build():
    x = _tensor(3, density=0.5)
    big = build_subm_rulebook(x.indices, SHAPE, 2, (3, 3, 3), (1, 1, 1))
    for kernel in ((1, 3, 3), (3, 1, 3), (3, 1, 1), (1, 1, 3), (1, 1, 1)):
        cut, fresh = big.restricted(kernel), build_subm_rulebook(x.indices, SHAPE, 2, kernel, (1, 1, 1))
        assert cut.counts == fresh.counts and cut.center == fresh.center
        assert torch.equal(cut.in_idx, fresh.in_idx) and torch.equal(cut.out_idx, fresh.out_idx)
    with pytest.raises(ValueError, match="cannot restrict"):
        big.restricted((5, 1, 1))


def test_rulebooks_are_reused_across_keys_of_the_same_sites():
    x = _tensor(4, density=0.4)
    a = SubMConv3d(2, 2, (3, 3, 3), indice_key="a", dtype=torch.float64)
    b = SubMConv3d(2, 2, (3, 3, 3), indice_key="b", dtype=torch.float64)
    c = SubMConv3d(2, 2, (3, 1, 3), indice_key="c", dtype=torch.float64)
    down = SparseConv3d(2, 2, 3, stride=2, padding=1, indice_key="d", dtype=torch.float64)
    up = SparseInverseConv3d(2, 2, 3, indice_key="d", dtype=torch.float64)
    h = c(b(a(x)))
    assert h.indice_dict["b"] is h.indice_dict["a"]  # same sites, same kernel: one rulebook
    assert h.indice_dict["c"].lookup is h.indice_dict["a"].lookup  # cut from 3x3x3, same table
    fresh = build_subm_rulebook(x.indices, SHAPE, 2, (3, 1, 3), (1, 1, 1))
    assert torch.equal(h.indice_dict["c"].in_idx, fresh.in_idx)
    # After a down/up round trip the sites are the same tensor again, so the cache still applies.
    z = up(down(h))
    assert z.indices is x.indices
    e = SubMConv3d(2, 2, (3, 1, 3), indice_key="e", dtype=torch.float64)
    assert e(z).indice_dict["e"] is h.indice_dict["c"]
    # Same coordinates in a new tensor object: built afresh, equal pairs.
    other = SparseConvTensor(x.features, x.indices.clone(), SHAPE, 2, indice_dict=dict(h.indice_dict))
    rb = e(other).indice_dict["e"]
    assert rb is not h.indice_dict["c"] and torch.equal(rb.in_idx, fresh.in_idx)
