"""Exact gradients of the gather-GEMM-scatter autograd Function (gradcheck, float64, tiny grids)."""

from __future__ import annotations

import pytest
import torch
from torch.autograd import gradcheck
from torch.func import functional_call

from lcps_model.nn.sparse import SparseConv3d, SparseConvTensor, SparseInverseConv3d, SubMConv3d
from lcps_model.nn.sparse.synthetic import random_sparse_tensor


def _tiny(seed: int) -> SparseConvTensor:
    gen = torch.Generator().manual_seed(seed)
    return random_sparse_tensor((4, 3, 3), 2, 2, 0.3, gen, with_corners=False)


def _check(module: torch.nn.Module, x: SparseConvTensor, prepare=None) -> None:
    weight = module.weight.detach().clone().requires_grad_(True)
    bias = module.bias.detach().clone().requires_grad_(True)
    feats = x.features.detach().clone().requires_grad_(True)

    def fn(f, w, b):
        inp = x.replace_feature(f)
        if prepare is not None:
            inp = prepare(inp)
        return functional_call(module, {"weight": w, "bias": b}, (inp,)).features

    assert gradcheck(fn, (feats, weight, bias), eps=1e-6, atol=1e-8)


@pytest.mark.parametrize("kernel", [(3, 3, 3), (1, 3, 3)])
def test_subm_gradcheck(kernel):
    x = _tiny(0)
    assert x.indices.shape[0] >= 4
    _check(SubMConv3d(2, 3, kernel, dtype=torch.float64), x)


def test_sparse_conv_gradcheck():
    _check(SparseConv3d(2, 3, 3, stride=2, padding=1, dtype=torch.float64), _tiny(1))


def test_inverse_conv_gradcheck():
    x = _tiny(2)
    down = SparseConv3d(2, 2, 3, stride=(2, 2, 1), padding=1, indice_key="k", dtype=torch.float64)
    with torch.no_grad():
        y = down(x)
    up = SparseInverseConv3d(2, 3, 3, indice_key="k", dtype=torch.float64)
    _check(up, y)


def test_gradients_reach_every_parameter_and_match_dense():
    x = _tiny(3)
    conv = SubMConv3d(2, 3, 3, dtype=torch.float64)
    feats = x.features.detach().clone().requires_grad_(True)
    y = conv(x.replace_feature(feats))
    target = torch.randn(y.features.shape, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    (y.features * target).sum().backward()
    dense_in = x.replace_feature(feats.detach().clone().requires_grad_(True))
    w = conv.weight.detach().clone().requires_grad_(True)
    ref = torch.nn.functional.conv3d(dense_in.dense(), w.permute(0, 4, 1, 2, 3), padding=1)
    b, i, j, k = x.indices.long().unbind(1)
    (ref.permute(0, 2, 3, 4, 1)[b, i, j, k] * target).sum().backward()
    assert torch.allclose(conv.weight.grad, w.grad, atol=1e-12, rtol=0)
    assert torch.allclose(feats.grad, dense_in.features.grad, atol=1e-12, rtol=0)
    assert torch.allclose(conv.bias.grad, target.sum(0), atol=1e-12, rtol=0)


def test_frozen_inputs_get_no_gradient():
    x = _tiny(5)
    conv = SubMConv3d(2, 3, 3, bias=False, dtype=torch.float64)
    conv.weight.requires_grad_(False)
    feats = x.features.detach().clone().requires_grad_(True)
    conv(x.replace_feature(feats)).features.sum().backward()
    assert feats.grad is not None and conv.weight.grad is None
