"""Heads: the column max-pool (spconv semantics), polar padding, BEV U-Net, offset / FOG heads."""

import torch

from lcps_model.nn.backbone import Cylinder3D
from lcps_model.nn.bev_unet import BevUNet, DropBlock2d
from lcps_model.nn.heads import BevConvHead, InstanceDecoder, PolarConv2d, SemanticHead, bev_dense, column_max_pool
from lcps_model.nn.sparse import SparseConvTensor


def _dense_reference(features, indices, batch, shape):
    """max(0, max over active voxels) per column, from a dense tensor whose empty cells are -inf."""
    r, p, z = shape
    dense = torch.full((batch, features.shape[1], r, p, z), float("-inf"))
    i = indices.long()
    dense[i[:, 0], :, i[:, 1], i[:, 2], i[:, 3]] = features
    return dense.max(dim=4).values.clamp_min(0.0)  # (B, C, R, P)


def test_column_max_pool_starts_at_zero_like_spconv():
    # The official spconv check: column (0, 0) [-1, 2] and [-3, -0.5] -> [0, 2]; column (1, 0)
    # [-2, -4] -> [0, 0]. A fully occupied all-negative column gives 0 too (not its negative max).
    idx = torch.tensor([[0, 0, 0, 0], [0, 0, 0, 1], [0, 1, 0, 2]], dtype=torch.int32)
    feats = torch.tensor([[-1.0, 2.0], [-3.0, -0.5], [-2.0, -4.0]], requires_grad=True)
    pooled = column_max_pool(SparseConvTensor(feats, idx, [2, 1, 3], 1))
    assert pooled.indices.tolist() == [[0, 0, 0, 0], [0, 1, 0, 0]]
    assert list(pooled.spatial_shape) == [2, 1, 1]
    assert pooled.features.tolist() == [[0.0, 2.0], [0.0, 0.0]]
    pooled.features.sum().backward()
    assert feats.grad.tolist() == [[0.0, 1.0], [0.0, 0.0], [0.0, 0.0]]
    full = torch.tensor([[0, 0, 0, k] for k in range(3)], dtype=torch.int32)
    out = column_max_pool(SparseConvTensor(-torch.rand(3, 2) - 0.1, full, [1, 1, 3], 1))
    assert out.features.tolist() == [[0.0, 0.0]]


def test_column_max_pool_equals_dense_reference_and_sorted_sites():
    shape = (5, 6, 3)
    g = torch.Generator().manual_seed(0)
    keys = torch.randperm(2 * 5 * 6 * 3, generator=g)[:70].sort().values
    idx = torch.stack((keys // 90, keys // 18 % 5, keys // 3 % 6, keys % 3), 1).int()
    feats = torch.randn(idx.shape[0], 4, generator=g)
    pooled = column_max_pool(SparseConvTensor(feats, idx, list(shape), 2))
    cols = pooled.indices.long()
    flat = (cols[:, 0] * 5 + cols[:, 1]) * 6 + cols[:, 2]
    assert bool((flat[1:] > flat[:-1]).all()) and bool((cols[:, 3] == 0).all())
    assert pooled.indices.shape[0] == torch.unique(keys // 3).numel()
    ref = _dense_reference(feats, idx, 2, shape)
    occupied = ref.new_zeros(2, 5, 6, dtype=torch.bool)
    occupied[idx[:, 0].long(), idx[:, 1].long(), idx[:, 2].long()] = True
    dense = bev_dense(pooled)
    assert dense.shape == (2, 4, 5, 6)
    torch.testing.assert_close(dense, torch.where(occupied[:, None], ref, torch.zeros(())))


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


def test_bev_unet_official_size_and_contract():
    assert sum(p.numel() for p in BevUNet(128).parameters()) == 8_054_497  # official BEV_Unet(128)
    net = BevUNet(8, (8, 8, 16, 32), 4, dropblock_prob=0.5, dropblock_size=3)
    x = torch.randn(2, 8, 48, 36, generator=torch.Generator().manual_seed(2))  # 6 x 4 -> 12 x 8, padded to 12 x 9
    y = net(x)
    assert y.shape == (2, 1, 48, 36) and y.dtype == torch.float32 and bool(torch.isfinite(y).all())
    y.sum().backward()
    for name, p in net.named_parameters():
        assert p.grad is not None and bool(p.grad.abs().sum() > 0), name
    net.eval()
    with torch.no_grad():
        torch.testing.assert_close(net(x)[:1], net(x[:1]))  # eval: per frame, no DropBlock


def test_bev_unet_has_no_sigmoid():
    net = BevUNet(4, (4, 4, 8, 8), 4, dropblock_prob=0.0).eval()
    torch.nn.init.constant_(net.out.bias, -3.0)
    torch.nn.init.zeros_(net.out.weight)
    with torch.no_grad():
        assert bool((net(torch.randn(1, 4, 16, 16)) == -3.0).all())


def test_dropblock_drops_squares_and_rescales_in_training_only():
    drop = DropBlock2d(0.3, 3)
    x = torch.ones(4, 2, 20, 20)
    drop.eval()
    assert drop(x) is x
    drop.train()
    torch.manual_seed(0)
    y = drop(x)
    zero = y[:, 0] == 0
    assert bool(zero.any()) and bool((y[:, 0] == y[:, 1]).all())  # the same block in every channel
    kept = (~zero).sum()
    torch.testing.assert_close(y[:, 0][~zero], torch.full((int(kept),), zero.numel() / float(kept)))
    assert DropBlock2d(0.0, 7).train()(x) is x


def test_offset_and_fog_head_contract():
    head = BevConvHead(6, 4, 2)
    idx = torch.tensor([[0, 1, 1, 0], [0, 2, 3, 0], [1, 0, 0, 0]], dtype=torch.int32)
    x = SparseConvTensor(torch.randn(3, 6, generator=torch.Generator().manual_seed(4)), idx, [4, 5, 1], 2)
    y = head(x)
    assert y.shape == (2, 2, 4, 5) and y.dtype == torch.float32
    y.sum().backward()
    for name, p in head.named_parameters():
        assert p.grad is not None and bool(p.grad.abs().sum() > 0), name
    # Empty columns see only the 2-D conv's bias (the compression has no sites there).
    with torch.no_grad():
        torch.nn.init.zeros_(head.conv.conv.weight)
        torch.nn.init.constant_(head.conv.conv.bias, 0.25)
        assert bool((head(x) == 0.25).all())


def test_instance_decoder_reads_the_trunk_and_reuses_its_rulebooks():
    shape = (24, 18, 8)
    trunk_net = Cylinder3D(4, (8, 16, 16, 24, 24), shape)
    g = torch.Generator().manual_seed(5)
    keys = torch.randperm(24 * 18 * 8, generator=g)[:200].sort().values
    idx = torch.stack((torch.zeros_like(keys), keys // 144, keys // 8 % 18, keys % 8), 1).int()
    trunk = trunk_net.forward_trunk(torch.randn(200, 4, generator=g), idx, 1)
    before = set(trunk.semantic.indice_dict)
    dec = InstanceDecoder(16, 16)
    out = dec(trunk)
    assert torch.equal(out.indices, idx) and out.features.shape == (200, 32) == (200, dec.out_channels)
    assert set(out.indice_dict) == before  # no new rulebook: same sites, same keys as the trunk
    out.features.sum().backward()
    for name, p in dec.named_parameters():
        assert p.grad is not None and bool(p.grad.abs().sum() > 0), name


def test_semantic_head_contract():
    head = SemanticHead(6, 5)
    idx = torch.tensor([[0, 1, 1, 1], [0, 1, 2, 1], [1, 0, 0, 0]], dtype=torch.int32)
    x = SparseConvTensor(torch.randn(3, 6), idx, [4, 4, 4], 2)
    logits = head(x)
    assert logits.shape == (3, 5) and logits.dtype == torch.float32
    logits.sum().backward()
    for name, p in head.named_parameters():
        assert p.grad is not None and bool(p.grad.abs().sum() > 0), name
