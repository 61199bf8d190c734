"""Heads: BEV max over z against the dense reference, polar padding, head contracts."""

import torch

from lcps_model.heads import BevHead, PolarConv2d, SemanticHead, bev_max_pool
from lcps_model.sparse import SparseConvTensor


def _dense_reference(features, indices, batch, shape):
    r, p, z = shape
    dense = torch.zeros(batch, features.shape[1], r, p, z)
    i = indices.long()
    dense[i[:, 0], :, i[:, 1], i[:, 2], i[:, 3]] = features
    return dense.max(dim=4).values  # (B, C, R, P)


def test_bev_max_pool_equals_dense_max_over_z():
    shape = (5, 6, 3)
    g = torch.Generator().manual_seed(0)
    keys = torch.randperm(2 * 5 * 6 * 3, generator=g)[:70]
    idx = torch.stack((keys // 90, keys // 18 % 5, keys // 3 % 6, keys % 3), 1).int()
    # Add a fully occupied column with all-negative features: its max stays negative.
    full = torch.tensor([[1, 4, 5, k] for k in range(3)], dtype=torch.int32)
    idx = torch.cat((idx[~((idx[:, 0] == 1) & (idx[:, 1] == 4) & (idx[:, 2] == 5))], full))
    feats = torch.randn(idx.shape[0], 4, generator=g)
    feats[-3:] = -torch.rand(3, 4, generator=g) - 0.1
    bev = bev_max_pool(feats, idx, 2, shape)
    assert bev.shape == (2, 4, 5, 6)
    torch.testing.assert_close(bev, _dense_reference(feats, idx, 2, shape))
    assert bool((bev[1, :, 4, 5] < 0).all())


def test_bev_max_pool_partial_column_includes_empty_zero():
    idx = torch.tensor([[0, 0, 1, 0], [0, 0, 1, 1]], dtype=torch.int32)
    feats = torch.tensor([[-2.0], [-1.0]], requires_grad=True)
    bev = bev_max_pool(feats, idx, 1, (1, 2, 3))
    assert bev.tolist() == [[[[0.0, 0.0]]]]
    bev.sum().backward()
    assert bool(torch.isfinite(feats.grad).all())


def test_polar_conv_pads_phi_circularly_and_rho_with_zeros():
    conv = PolarConv2d(1, 1, 3, bias=False)
    torch.nn.init.ones_(conv.conv.weight)
    out = conv(torch.ones(1, 1, 4, 5))
    # Every phi column sees 3 neighbours (wrap-around); rho rows 0 and 3 see only 2 rows.
    assert out[0, 0].tolist() == [[6.0] * 5, [9.0] * 5, [9.0] * 5, [6.0] * 5]


def test_polar_conv_is_equivariant_to_phi_rotation():
    conv = PolarConv2d(3, 2, 3)
    x = torch.randn(2, 3, 6, 8, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(conv(torch.roll(x, 3, dims=3)), torch.roll(conv(x), 3, dims=3))


def test_bev_head_contract():
    for out_ch, sigmoid in ((1, True), (2, False)):
        head = BevHead(8, (6, 4), out_ch, sigmoid=sigmoid)
        x = torch.randn(2, 8, 7, 9, generator=torch.Generator().manual_seed(2))
        y = head(x)
        assert y.shape == (2, out_ch, 7, 9) and y.dtype == torch.float32
        assert bool(torch.isfinite(y).all())
        if sigmoid:
            assert bool(((y > 0) & (y < 1)).all())
        y.sum().backward()
        for name, p in head.named_parameters():
            assert p.grad is not None and bool(p.grad.abs().sum() > 0), name


def test_bev_head_eval_is_per_frame():
    head = BevHead(4, (4,), 2)
    g = torch.Generator().manual_seed(3)
    head(torch.randn(2, 4, 5, 6, generator=g))
    head.eval()
    x = torch.randn(2, 4, 5, 6, generator=g)
    torch.testing.assert_close(head(x)[:1], head(x[:1]))


def test_semantic_head_contract():
    head = SemanticHead(6, 5)
    idx = torch.tensor([[0, 1, 1, 1], [0, 1, 2, 1], [1, 0, 0, 0]], dtype=torch.int32)
    x = SparseConvTensor(torch.randn(3, 6), idx, [4, 4, 4], 2)
    logits = head(x)
    assert logits.shape == (3, 5) and logits.dtype == torch.float32
    logits.sum().backward()
    for name, p in head.named_parameters():
        assert p.grad is not None and bool(p.grad.abs().sum() > 0), name
