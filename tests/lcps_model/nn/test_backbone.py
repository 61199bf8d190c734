"""Cylinder3D backbone: levels, output sites, gradients, eval independence, parameter count."""

import torch

from lcps_model.nn.backbone import Cylinder3D
from lcps_model.nn.backbone.blocks import ReconBlock
from lcps_model.nn.config import model_preset
from lcps_model.nn.sparse import SparseConvTensor

CHANNELS = (8, 16, 16, 24, 24)


def _sites(n, shape, batch, seed):
    """(n, 4) int32 unique random sites [b, r, p, z] in ``batch`` frames of a ``shape`` grid."""
    g = torch.Generator().manual_seed(seed)
    r, p, z = shape
    keys = torch.randperm(batch * r * p * z, generator=g)[:n].sort().values
    return torch.stack((keys // (r * p * z), keys // (p * z) % r, keys // z % p, keys % z), 1).int()


def test_output_sites_widths_and_gradients():
    shape = (24, 18, 8)
    net = Cylinder3D(4, CHANNELS, shape)
    idx = _sites(300, shape, 2, seed=0)
    feats = torch.randn(300, 4, generator=torch.Generator().manual_seed(1))
    out = net(feats, idx, 2)
    assert torch.equal(out.indices, idx)
    assert out.features.shape == (300, 2 * CHANNELS[1]) == (300, net.out_channels)
    assert out.features.dtype == torch.float32 and bool(torch.isfinite(out.features).all())
    out.features.sum().backward()
    for name, p in net.named_parameters():
        assert p.grad is not None and bool(p.grad.abs().sum() > 0), name


def test_downsampling_levels_match_official_grid():
    # Four downsamplings of 480 x 360 x 32; the first two also halve z (official height pooling).
    net = Cylinder3D(4, (4, 4, 4, 4, 4), (480, 360, 32)).eval()
    seen = []
    for block in net.down:
        block.pool.register_forward_hook(lambda m, i, o: seen.append(list(o.spatial_shape)))
    with torch.no_grad():
        out = net(torch.randn(50, 4), _sites(50, (480, 360, 32), 1, seed=2), 1)
    assert seen == [[240, 180, 16], [120, 90, 8], [60, 45, 8], [30, 23, 8]]
    assert list(out.spatial_shape) == [480, 360, 32]


def test_eval_frame_does_not_depend_on_batch_mates():
    shape = (24, 18, 8)
    net = Cylinder3D(4, CHANNELS, shape)
    g = torch.Generator().manual_seed(3)
    net(torch.randn(200, 4, generator=g), _sites(200, shape, 1, seed=4), 1)  # move BN statistics
    net.eval()
    a_idx = _sites(150, shape, 1, seed=5)
    a_feat = torch.randn(150, 4, generator=g)
    b_idx = _sites(120, shape, 1, seed=6)
    b_idx[:, 0] = 1
    b_feat = torch.randn(120, 4, generator=g)
    with torch.no_grad():
        alone = net(a_feat, a_idx, 1).features
        both = net(torch.cat((a_feat, b_feat)), torch.cat((a_idx, b_idx)), 2).features
    torch.testing.assert_close(both[:150], alone, atol=1e-5, rtol=1e-5)


def test_recon_block_gates_hand_computed():
    # Zero conv weights and fresh BN in eval: each gate is sigmoid(0) = 0.5, so out = 1.5 * x.
    block = ReconBlock(3, 3, key="t").eval()
    for p in block.parameters():
        if p.ndim == 5:
            torch.nn.init.zeros_(p)
    idx = _sites(20, (6, 6, 6), 1, seed=7)
    x = SparseConvTensor(torch.randn(20, 3), idx, [6, 6, 6], 1)
    with torch.no_grad():
        torch.testing.assert_close(block(x).features, 1.5 * x.features)


def test_nuscenes_backbone_parameter_count():
    cfg = model_preset("nuscenes")
    with torch.device("meta"):  # no memory, no init time
        net = Cylinder3D(cfg.backbone_in_dim, cfg.backbone_channels, cfg.grid.shape)
    count = sum(p.numel() for p in net.parameters())
    print(f"Cylinder3D nuScenes backbone: {count / 1e6:.2f} M parameters (docs/design.md, Network, Backbone: 55.7 M)")
    assert net.out_channels == 128
    assert 55.6e6 < count < 55.8e6
