"""Sparse convs of lcps_model.nn.sparse against dense conv3d / conv_transpose3d (float64, exact)."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from lcps_model.nn.sparse import SparseConv3d, SparseConvTensor, SparseInverseConv3d, SubMConv3d
from lcps_model.nn.sparse.rulebook import build_conv_rulebook, build_subm_rulebook
from lcps_model.nn.sparse.synthetic import random_sparse_tensor

SHAPE = (7, 6, 5)
TOL = 1e-12


def _tensor(seed: int, channels: int = 3, dtype: torch.dtype = torch.float64) -> SparseConvTensor:
    gen = torch.Generator().manual_seed(seed)
    return random_sparse_tensor(SHAPE, 3, channels, 0.25, gen, dtype=dtype, empty_batches=(1,))


def _module(cls, *args, seed: int, dtype=torch.float64, **kwargs):
    mod = cls(*args, dtype=dtype, **kwargs)
    mod.reset_parameters(torch.Generator().manual_seed(seed))
    return mod


def _at(dense: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
    b, i, j, k = indices.long().unbind(1)
    return dense.permute(0, 2, 3, 4, 1)[b, i, j, k]


def _dense_weight(mod) -> torch.Tensor:
    return mod.weight.permute(0, 4, 1, 2, 3)  # [C_out, C_in, k0, k1, k2] for conv3d


def _site_keys(indices: torch.Tensor) -> set[tuple[int, ...]]:
    return {tuple(r) for r in indices.tolist()}


@pytest.mark.parametrize("kernel", [(3, 3, 3), (1, 3, 3), (3, 1, 3), (3, 3, 1)])
def test_subm_equals_dense_conv_at_active_sites(kernel):
    x = _tensor(1)
    conv = _module(SubMConv3d, 3, 4, kernel, padding=tuple(k // 2 for k in kernel), seed=2)
    y = conv(x)
    assert torch.equal(y.indices, x.indices) and y.spatial_shape == list(SHAPE)
    ref = F.conv3d(x.dense(), _dense_weight(conv), conv.bias, padding=tuple(k // 2 for k in kernel))
    assert torch.allclose(y.features, _at(ref, x.indices), atol=TOL, rtol=0)
    assert y.features.dtype == torch.float64 and torch.isfinite(y.features).all()


def test_subm_dilation_matches_dense():
    x = _tensor(3)
    conv = _module(SubMConv3d, 3, 2, 3, dilation=2, seed=4)
    ref = F.conv3d(x.dense(), _dense_weight(conv), conv.bias, padding=2, dilation=2)
    assert torch.allclose(conv(x).features, _at(ref, x.indices), atol=TOL, rtol=0)


def test_subm_hand_computed_two_sites():
    # Sites (0,1,1,1) and (0,1,1,2) are k-neighbours; identity-free weights make the sums explicit.
    idx = torch.tensor([[0, 1, 1, 1], [0, 1, 1, 2], [0, 3, 3, 0]], dtype=torch.int32)
    x = SparseConvTensor(torch.tensor([[1.0], [10.0], [100.0]], dtype=torch.float64), idx, [4, 4, 3], 1)
    conv = SubMConv3d(1, 1, (1, 1, 3), bias=False, dtype=torch.float64)
    with torch.no_grad():
        conv.weight.copy_(torch.tensor([2.0, 3.0, 5.0], dtype=torch.float64).view(1, 1, 1, 3, 1))
    # out[o] = 2 x[o - k] + 3 x[o] + 5 x[o + k]
    expected = torch.tensor([[3 * 1 + 5 * 10], [2 * 1 + 3 * 10], [3 * 100]], dtype=torch.float64)
    assert torch.equal(conv(x).features, expected)


CONV_CASES = [
    ((3, 3, 3), (2, 2, 2), (1, 1, 1), (1, 1, 1)),
    ((3, 3, 3), (2, 2, 1), (1, 1, 1), (1, 1, 1)),
    ((2, 2, 2), (2, 2, 2), (0, 0, 0), (1, 1, 1)),
    ((1, 3, 3), (1, 2, 2), (0, 1, 1), (1, 1, 1)),
    ((3, 3, 1), (1, 1, 1), (0, 0, 0), (1, 1, 1)),
    ((3, 3, 3), (2, 1, 2), (2, 0, 1), (2, 1, 1)),
]


@pytest.mark.parametrize("kernel,stride,padding,dilation", CONV_CASES)
def test_sparse_conv_equals_dense_conv_at_output_sites(kernel, stride, padding, dilation):
    x = _tensor(5)
    conv = _module(SparseConv3d, 3, 4, kernel, stride=stride, padding=padding, dilation=dilation, seed=6)
    y = conv(x)
    args = {"stride": stride, "padding": padding, "dilation": dilation}
    ref = F.conv3d(x.dense(), _dense_weight(conv), conv.bias, **args)
    assert y.spatial_shape == list(ref.shape[2:])
    occupancy = (x.dense()[:, :1] != 0).to(torch.float64)
    touched = F.conv3d(occupancy, torch.ones((1, 1, *kernel), dtype=torch.float64), **args)[:, 0] > 0
    assert _site_keys(y.indices) == _site_keys(torch.nonzero(touched))
    assert y.indices.dtype == torch.int32 and y.indices.shape[0] == len(_site_keys(y.indices))
    assert not (y.indices[:, 0] == 1).any()  # the empty sample stays empty
    assert torch.allclose(y.features, _at(ref, y.indices), atol=TOL, rtol=0)


@pytest.mark.parametrize("kernel,stride,padding,dilation", CONV_CASES)
def test_inverse_conv_equals_conv_transpose_at_original_sites(kernel, stride, padding, dilation):
    x = _tensor(7)
    down = _module(SparseConv3d, 3, 4, kernel, stride=stride, padding=padding, dilation=dilation,
                   indice_key="down", seed=8)
    up = _module(SparseInverseConv3d, 4, 2, kernel, indice_key="down", seed=9)
    y = down(x)
    z = up(y)
    assert torch.equal(z.indices, x.indices) and z.spatial_shape == list(SHAPE)
    # Forward pairs: input i = o * s - p + k * d. The inverse sums W'[k] x'[o] into i over the same
    # pairs, which is exactly conv_transpose3d with the same s, p, d and weight [C_in', C_out', k].
    out_size = [(o - 1) * s - 2 * p + d * (k - 1) + 1
                for o, s, p, d, k in zip(y.spatial_shape, stride, padding, dilation, kernel)]
    output_padding = tuple(n - m for n, m in zip(SHAPE, out_size))
    ref = F.conv_transpose3d(y.dense(), up.weight.permute(4, 0, 1, 2, 3), up.bias, stride=stride,
                             padding=padding, output_padding=output_padding, dilation=dilation)
    assert ref.shape[2:] == SHAPE
    assert torch.allclose(z.features, _at(ref, x.indices), atol=TOL, rtol=0)


def test_float32_and_empty_input():
    x = _tensor(10, dtype=torch.float32)
    conv = _module(SubMConv3d, 3, 5, 3, seed=11, dtype=torch.float32)
    ref = F.conv3d(x.dense(), _dense_weight(conv), conv.bias, padding=1)
    assert torch.allclose(conv(x).features, _at(ref, x.indices), atol=1e-5, rtol=1e-5)
    empty = SparseConvTensor(torch.zeros(0, 3), torch.zeros(0, 4, dtype=torch.int32), list(SHAPE), 2)
    assert conv(empty).features.shape == (0, 5)
    down = _module(SparseConv3d, 3, 5, 3, stride=2, seed=12, dtype=torch.float32)
    assert down(empty).features.shape == (0, 5)


def test_sorted_key_lookup_equals_dense_table():
    x = _tensor(13)
    for build in (
        lambda m: build_subm_rulebook(x.indices, SHAPE, 3, (3, 1, 3), (1, 1, 1), dense_max_cells=m),
        lambda m: build_conv_rulebook(x.indices, SHAPE, 3, (3, 3, 3), (2, 2, 1), (1, 1, 1), (1, 1, 1),
                                      dense_max_cells=m),
    ):
        dense, sort = build(1 << 26), build(0)
        assert dense.counts == sort.counts and torch.equal(dense.out_indices, sort.out_indices)
        pairs_dense = sorted(zip(dense.in_idx.tolist(), dense.out_idx.tolist()))
        pairs_sort = sorted(zip(sort.in_idx.tolist(), sort.out_idx.tolist()))
        assert pairs_dense == pairs_sort and len(pairs_dense) > 0


def test_unet_chain_restores_sites_and_reuses_subm_rulebook():
    x = _tensor(14, channels=4)
    a = _module(SubMConv3d, 4, 4, (1, 3, 3), indice_key="s0", seed=15)
    b = _module(SubMConv3d, 4, 4, (1, 3, 3), indice_key="s0", seed=16)
    down = _module(SparseConv3d, 4, 8, 3, stride=(2, 2, 1), padding=1, indice_key="d0", seed=17)
    up = _module(SparseInverseConv3d, 8, 4, 3, indice_key="d0", seed=18)
    h = a(x)
    h2 = b(h)
    assert h2.indice_dict["s0"] is h.indice_dict["s0"]
    assert "s0" not in x.indice_dict  # outputs get a copy of the cache, as in spconv
    z = up(down(h2))
    assert torch.equal(z.indices, x.indices) and set(z.indice_dict) == {"s0", "d0"}
    assert z.replace_feature(z.features * 2).indice_dict is z.indice_dict


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_torch_backend_matches_cpu():
    x = _tensor(19)
    conv = _module(SubMConv3d, 3, 4, 3, indice_key="c", seed=20, backend="torch")
    cpu = conv(x).features
    xc = SparseConvTensor(x.features.cuda(), x.indices.cuda(), x.spatial_shape, x.batch_size)
    gpu = conv.cuda()(xc).features.cpu()
    assert torch.allclose(cpu, gpu, atol=1e-12, rtol=0)


def test_one_by_one_convs_are_per_site_linear_maps():
    x = _tensor(21)
    for cls in (SubMConv3d, SparseConv3d):
        conv = _module(cls, 3, 4, 1, seed=22)
        y = conv(x)
        expected = x.features @ conv.weight.reshape(4, 3).t() + conv.bias
        assert torch.equal(y.indices, x.indices) and torch.allclose(y.features, expected, atol=TOL, rtol=0)
    # A strided 1x1x1 conv keeps only the sites on the stride lattice.
    y = _module(SparseConv3d, 3, 4, 1, stride=2, seed=23)(x)
    assert _site_keys(y.indices) == {(b, i // 2, j // 2, k // 2) for b, i, j, k in x.indices.tolist()
                                     if i % 2 == 0 and j % 2 == 0 and k % 2 == 0}
