"""Point MLP and cylinder stream: scatter-max, layer layout, contract (shape, grad, eval independence)."""

import torch
from torch import nn

from lcps_model.nn.point_encoder import CylinderEncoder, PointMLP, scatter_max


def test_scatter_max_hand_computed():
    src = torch.tensor([[1.0, -5.0], [3.0, -7.0], [-2.0, -1.0], [0.5, -3.0]])
    index = torch.tensor([0, 0, 2, 2])
    out = scatter_max(src, index, 3)
    assert out[0].tolist() == [3.0, -5.0]
    assert out[2].tolist() == [0.5, -1.0]
    # an empty segment stays -inf; all-negative features keep their (negative) maximum, not 0.
    assert out[1].tolist() == [float("-inf"), float("-inf")]


def test_scatter_max_gradient_goes_to_the_winner():
    src = torch.tensor([[2.0], [5.0], [-1.0]], requires_grad=True)
    scatter_max(src, torch.tensor([0, 0, 1]), 2).sum().backward()
    assert src.grad.flatten().tolist() == [0.0, 1.0, 1.0]


def test_point_mlp_layout_is_official():
    mlp = PointMLP((64, 128, 256, 256))
    kinds = [type(m).__name__ for m in mlp.net]
    assert kinds == ["BatchNorm1d", "Linear", "BatchNorm1d", "ReLU", "Linear", "BatchNorm1d", "ReLU",
                     "Linear", "BatchNorm1d", "ReLU", "Linear"]
    dims = [(m.in_features, m.out_features) for m in mlp.net if isinstance(m, nn.Linear)]
    assert dims == [(9, 64), (64, 128), (128, 256), (256, 256)]


def _inputs(n=300, v=40, seed=0):
    g = torch.Generator().manual_seed(seed)
    feats = torch.randn(n, 9, generator=g)
    point_voxel = torch.cat((torch.arange(v), torch.randint(0, v, (n - v,), generator=g)))
    return feats, point_voxel


def test_encoder_contract_and_gradients():
    enc = CylinderEncoder((16, 32, 64, 64), 32)
    feats, point_voxel = _inputs()
    out = enc(feats, point_voxel, 40)
    assert out.point_features.shape == (300, 64) and out.point_features.dtype == torch.float32
    assert out.voxel_features.shape == (40, 32) and out.voxel_features.dtype == torch.float32
    assert bool(torch.isfinite(out.point_features).all()) and bool(torch.isfinite(out.voxel_features).all())
    (out.point_features.sum() + out.voxel_features.sum()).backward()
    for name, p in enc.named_parameters():
        assert p.grad is not None and bool(p.grad.abs().sum() > 0), name


def test_voxel_features_are_max_of_point_features():
    enc = CylinderEncoder((16, 32, 64, 64), 32).eval()
    feats, point_voxel = _inputs()
    out = enc(feats, point_voxel, 40)
    pooled = torch.stack([out.point_features[point_voxel == i].max(dim=0).values for i in range(40)])
    torch.testing.assert_close(out.voxel_features, enc.voxel_proj(pooled))


def test_eval_outputs_do_not_depend_on_other_points():
    enc = CylinderEncoder((16, 32, 64, 64), 32)
    enc(*_inputs(), 40)  # one training step moves the BN running statistics away from the init
    enc.eval()
    feats, point_voxel = _inputs()
    alone = enc(feats[:100], point_voxel[:100] % 10, 10)
    other, other_voxel = _inputs(seed=1)
    both = enc(torch.cat((feats[:100], other)), torch.cat((point_voxel[:100] % 10, other_voxel + 10)), 50)
    torch.testing.assert_close(both.point_features[:100], alone.point_features)
    torch.testing.assert_close(both.voxel_features[:10], alone.voxel_features)
