"""spconv 2.x against the pure-torch backend on CUDA, forward and backward (skipped without both).

Run on a GPU machine by ``benchmarks/gpu_check.sh``. float32 on both sides, so the tolerance is
relative to the size of the values.
"""

from __future__ import annotations

import pytest
import torch

from lcps_model.nn.backbone.cylinder3d import Cylinder3D
from lcps_model.nn.sparse import SparseConv3d, SparseConvTensor, SparseInverseConv3d, SubMConv3d, spconv_module
from lcps_model.nn.sparse.modules import _SparseConvBase
from lcps_model.nn.sparse.synthetic import random_sparse_tensor

pytestmark = pytest.mark.skipif(spconv_module() is None or not torch.cuda.is_available(),
                                reason="spconv.pytorch does not import or no CUDA")


def _close(a: torch.Tensor, b: torch.Tensor, rel: float = 1e-4) -> bool:
    return bool(((a - b).abs().max() <= rel * max(1.0, float(b.abs().max()))).item())


def _run(layers, x: SparseConvTensor, backend: str, grad_out: torch.Tensor):
    feats = x.features.detach().clone().requires_grad_(True)
    h = x.replace_feature(feats)
    for layer in layers:
        layer.backend = backend
        layer.zero_grad(set_to_none=True)
        h = layer(h)
    (h.features * grad_out).sum().backward()
    return h.dense().detach(), feats.grad.detach(), [layer.weight.grad.detach().clone() for layer in layers]


@pytest.mark.parametrize("kernel", [(3, 3, 3), (1, 3, 3), (3, 1, 3)])
def test_chain_forward_and_backward_match_spconv(kernel):
    gen = torch.Generator().manual_seed(3)
    x = random_sparse_tensor((24, 20, 8), 2, 8, 0.15, gen, dtype=torch.float32)
    x = SparseConvTensor(x.features.cuda(), x.indices.cuda(), x.spatial_shape, x.batch_size)
    layers = [SubMConv3d(8, 16, kernel, padding=tuple(k // 2 for k in kernel), indice_key="s"),
              SparseConv3d(16, 16, 3, stride=(2, 2, 1), padding=1, indice_key="d"),
              SubMConv3d(16, 16, 3, padding=1, indice_key="s2"),
              SparseInverseConv3d(16, 4, 3, indice_key="d")]
    for i, layer in enumerate(layers):
        layer.reset_parameters(torch.Generator().manual_seed(10 + i))
        layer.cuda()
    grad_out = torch.randn(x.indices.shape[0], 4, generator=gen).cuda()
    ours = _run(layers, x, "torch", grad_out)
    theirs = _run(layers, x, "spconv", grad_out)
    assert _close(ours[0], theirs[0]) and _close(ours[1], theirs[1])
    for a, b in zip(ours[2], theirs[2]):
        assert _close(a, b)


def test_backbone_forward_and_backward_match_spconv():
    gen = torch.Generator().manual_seed(5)
    x = random_sparse_tensor((48, 36, 16), 1, 8, 0.05, gen, dtype=torch.float32)
    torch.manual_seed(0)
    net = Cylinder3D(8, (8, 16, 16, 32, 32), (48, 36, 16)).cuda().eval()  # eval: BN uses running stats
    feats, idx = x.features.cuda(), x.indices.cuda()
    results = {}
    for backend in ("torch", "spconv"):
        for m in net.modules():
            if isinstance(m, _SparseConvBase):
                m.backend = backend
        net.zero_grad(set_to_none=True)
        f = feats.clone().requires_grad_(True)
        out = net(f, idx, 1)
        out.features.square().sum().backward()
        results[backend] = (out.features.detach(), f.grad.detach(),
                            [p.grad.detach().clone() for p in net.parameters() if p.grad is not None])
    ours, theirs = results["torch"], results["spconv"]
    assert _close(ours[0], theirs[0], 1e-3) and _close(ours[1], theirs[1], 1e-3)
    assert len(ours[2]) == len(theirs[2]) > 0
    for a, b in zip(ours[2], theirs[2]):
        assert _close(a, b, 1e-3)
