"""SparseConvTensor contract, error messages, indice-key rules, backend selection, spconv parity."""

from __future__ import annotations

import pytest
import torch

from lcps_model.nn.sparse import (
    SparseConv3d,
    SparseConvTensor,
    SparseInverseConv3d,
    SubMConv3d,
    backend_name,
    spconv_module,
)
from lcps_model.nn.sparse.synthetic import random_sparse_tensor

IDX = torch.tensor([[0, 0, 0, 0], [0, 2, 1, 3], [1, 3, 2, 1]], dtype=torch.int32)
FEATS = torch.ones(3, 2)


def _tensor(seed: int = 0) -> SparseConvTensor:
    return random_sparse_tensor((6, 5, 4), 2, 2, 0.3, torch.Generator().manual_seed(seed),
                                dtype=torch.float32)


def test_dense_places_rows_at_sites():
    x = SparseConvTensor(torch.tensor([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]), IDX, [4, 3, 4], 2)
    d = x.dense()
    assert d.shape == (2, 2, 4, 3, 4)
    assert d[0, :, 2, 1, 3].tolist() == [3.0, 4.0] and d[1, :, 3, 2, 1].tolist() == [5.0, 6.0]
    assert d.abs().sum() == 21.0
    assert x.dense(channels_first=False).shape == (2, 4, 3, 4, 2)


@pytest.mark.parametrize("indices,err,match", [
    (IDX.float(), TypeError, "int32"),
    (IDX.long(), TypeError, r"indices.int\(\)"),
    (IDX[:, :3], ValueError, r"shape \(N, 4\)"),
    (IDX[:2], ValueError, "N = indices rows"),
])
def test_bad_indices_type_and_shape(indices, err, match):
    with pytest.raises(err, match=match):
        SparseConvTensor(FEATS, indices, [4, 3, 4], 2)


@pytest.mark.parametrize("row,match", [
    ([0, 4, 0, 0], r"i = 4 not in \[0, 4\)"),
    ([0, 0, -1, 0], r"j = -1 not in \[0, 3\)"),
    ([0, 0, 0, 4], r"k = 4 not in \[0, 4\)"),
    ([2, 0, 0, 0], r"batch = 2 not in \[0, 2\)"),
])
def test_out_of_range_coordinates_are_named(row, match):
    idx = IDX.clone()
    idx[1] = torch.tensor(row, dtype=torch.int32)
    with pytest.raises(ValueError, match=match):
        SparseConvTensor(FEATS, idx, [4, 3, 4], 2)


def test_bad_shape_batch_features_and_duplicates():
    with pytest.raises(ValueError, match="spatial_shape"):
        SparseConvTensor(FEATS, IDX, [4, 3], 2)
    with pytest.raises(ValueError, match="batch_size"):
        SparseConvTensor(FEATS, IDX, [4, 3, 4], 0)
    x = SparseConvTensor(FEATS, IDX, [4, 3, 4], 2)
    with pytest.raises(ValueError, match="replace_feature"):
        x.features = FEATS
    with pytest.raises(ValueError, match="N = 3 sites"):
        x.replace_feature(torch.ones(2, 2))
    dup = SparseConvTensor(FEATS, IDX[[0, 1, 1]].contiguous(), [4, 3, 4], 2)
    for conv in (SubMConv3d(2, 2, 3), SparseConv3d(2, 2, 3, stride=2)):
        with pytest.raises(ValueError, match="1 duplicated site"):
            conv(dup)


def test_module_input_errors():
    x = _tensor()
    with pytest.raises(ValueError, match="expects 3 input channels"):
        SubMConv3d(3, 4, 3)(x)
    with pytest.raises(TypeError, match="float64"):
        SubMConv3d(2, 4, 3, dtype=torch.float64)(x)
    with pytest.raises(TypeError, match="SparseConvTensor"):
        SubMConv3d(2, 4, 3)(x.features)
    with pytest.raises(ValueError, match="odd kernel"):
        SubMConv3d(2, 2, (2, 3, 3))
    with pytest.raises(ValueError, match="indice_key"):
        SparseInverseConv3d(2, 2, 3)
    with pytest.raises(ValueError, match="kernel_size"):
        SparseConv3d(2, 2, (3, 3))


def test_indice_key_rules_follow_spconv():
    x = _tensor(1)
    h = SubMConv3d(2, 2, (1, 3, 3), indice_key="pre")(x)
    with pytest.raises(ValueError, match="same kernel_size"):
        SubMConv3d(2, 2, (3, 1, 3), indice_key="pre")(h)
    down = SparseConv3d(2, 2, 3, stride=2, padding=1, indice_key="down")
    y = down(h)
    with pytest.raises(ValueError, match="unique key"):
        SparseConv3d(2, 2, 3, stride=2, padding=1, indice_key="down")(y)
    with pytest.raises(ValueError, match="kernel_size"):
        SparseInverseConv3d(2, 2, 2, indice_key="down")(y)
    with pytest.raises(ValueError, match="available keys"):
        SparseInverseConv3d(2, 2, 3, indice_key="missing")(y)
    with pytest.raises(ValueError, match="SubMConv3d"):
        SparseInverseConv3d(2, 2, (1, 3, 3), indice_key="pre")(y)
    wrong_sites = SparseConvTensor(h.features, h.indices, h.spatial_shape, 2, indice_dict=y.indice_dict)
    with pytest.raises(ValueError, match="paired SparseConv3d produced"):
        SparseInverseConv3d(2, 2, 3, indice_key="down")(wrong_sites)


def test_state_dict_layout_is_spconv2():
    conv = SubMConv3d(3, 5, (1, 3, 3), bias=True, indice_key="a")
    sd = conv.state_dict()
    assert list(sd) == ["weight", "bias"]
    assert sd["weight"].shape == (5, 1, 3, 3, 3) and sd["bias"].shape == (5,)
    assert SparseInverseConv3d(4, 6, (3, 3, 1), indice_key="d", bias=False).weight.shape == (6, 3, 3, 1, 4)
    other = SubMConv3d(3, 5, (1, 3, 3), bias=True)
    other.load_state_dict(sd)
    assert torch.equal(other.weight, conv.weight)


def test_reset_parameters_uses_explicit_generator():
    a, b = SubMConv3d(4, 4, 3), SubMConv3d(4, 4, 3)
    a.reset_parameters(torch.Generator().manual_seed(3))
    b.reset_parameters(torch.Generator().manual_seed(3))
    assert torch.equal(a.weight, b.weight) and a.weight.abs().max() <= 1 / (4 * 27) ** 0.5


def test_backend_selection_on_cpu():
    assert backend_name("cpu") == "torch"
    x = _tensor(2)
    with pytest.raises(ValueError, match="backend='spconv' needs CUDA"):
        SubMConv3d(2, 2, 3, backend="spconv")(x)
    with pytest.raises(ValueError, match="unknown sparse backend"):
        SubMConv3d(2, 2, 3, backend="minkowski")


@pytest.mark.skipif(spconv_module() is None or not torch.cuda.is_available(),
                    reason="spconv.pytorch does not import or no CUDA")
def test_spconv_parity_and_checkpoint_exchange():
    sp = spconv_module()
    x = random_sparse_tensor((20, 18, 8), 2, 8, 0.2, torch.Generator().manual_seed(4), dtype=torch.float32)
    xc = SparseConvTensor(x.features.cuda(), x.indices.cuda(), x.spatial_shape, x.batch_size)
    layers = [SubMConv3d(8, 8, (1, 3, 3), indice_key="s"), SparseConv3d(8, 8, 3, stride=2, padding=1,
              indice_key="d"), SparseInverseConv3d(8, 4, 3, indice_key="d")]
    native = [sp.SubMConv3d(8, 8, [1, 3, 3], indice_key="s"), sp.SparseConv3d(8, 8, 3, 2, 1, indice_key="d"),
              sp.SparseInverseConv3d(8, 4, 3, indice_key="d")]
    outs = {}
    for backend in ("torch", "spconv"):
        h = xc
        for layer in layers:
            layer.backend = backend
            h = layer.cuda()(h)
            outs.setdefault(backend, []).append(h.dense())
    for a, b in zip(outs["torch"], outs["spconv"]):
        assert torch.allclose(a, b, atol=1e-4, rtol=1e-4)
    for ours, theirs in zip(layers, native):
        theirs.load_state_dict(ours.state_dict())  # same names and layout, no conversion
        assert torch.equal(theirs.weight.cpu(), ours.weight.cpu())


class _FakeSpconv:
    """Stands in for ``spconv.pytorch`` (same constructor and tensor signatures), computing with the
    torch backend, so the module-boundary conversion is tested on machines without spconv."""

    class SparseConvTensor:
        def __init__(self, features, indices, spatial_shape, batch_size, indice_dict=None):
            self.features, self.indices = features, indices
            self.spatial_shape, self.batch_size = spatial_shape, batch_size
            self.indice_dict = {} if indice_dict is None else indice_dict

    @staticmethod
    def _wrap(cls):
        class Wrapped(cls):
            def forward(self, sx):
                assert isinstance(sx, _FakeSpconv.SparseConvTensor) and isinstance(sx.spatial_shape, list)
                # Cache entries are boxed so they look foreign, like spconv's IndiceData.
                unboxed = {k: v[0] if isinstance(v, tuple) else v for k, v in sx.indice_dict.items()}
                x = SparseConvTensor(sx.features, sx.indices, sx.spatial_shape, sx.batch_size,
                                     indice_dict=unboxed)
                y = super().forward(x)
                boxed = {k: (v,) for k, v in y.indice_dict.items()}
                return _FakeSpconv.SparseConvTensor(y.features, y.indices, y.spatial_shape, y.batch_size,
                                                    indice_dict=boxed)

        return lambda *args, **kwargs: Wrapped(*args, backend="torch", **kwargs)


_FakeSpconv.SubMConv3d = _FakeSpconv._wrap(SubMConv3d)
_FakeSpconv.SparseConv3d = _FakeSpconv._wrap(SparseConv3d)
_FakeSpconv.SparseInverseConv3d = _FakeSpconv._wrap(SparseInverseConv3d)


def test_spconv_boundary_conversion_with_stand_in(monkeypatch):
    import lcps_model.nn.sparse.modules as modules

    monkeypatch.setattr(modules, "spconv_module", lambda: _FakeSpconv)
    monkeypatch.setattr(modules, "resolve_backend", lambda requested, device: "spconv"
                        if requested == "auto" else "torch")
    x = _tensor(5)
    feats = x.features.clone().requires_grad_(True)
    x = x.replace_feature(feats)
    chain = [SubMConv3d(2, 3, (3, 1, 3), indice_key="s"), SparseConv3d(3, 4, 3, stride=2, padding=1,
             indice_key="d"), SparseInverseConv3d(4, 2, 3, indice_key="d")]
    results = {}
    for backend in ("torch", "auto"):
        h = x
        for layer in chain:
            layer.backend = backend
            h = layer(h)
        assert isinstance(h, SparseConvTensor) and torch.equal(h.indices, x.indices)
        feats.grad = None
        for layer in chain:
            layer.zero_grad()
        h.features.square().sum().backward()
        results[backend] = (h.features.detach(), feats.grad.clone(), chain[1].weight.grad.clone())
    for a, b in zip(results["torch"], results["auto"]):
        assert torch.allclose(a, b, atol=1e-6, rtol=0)
    # The stand-in module shares the Parameter and stays out of the state dict.
    assert chain[0]._spconv_impl.weight is chain[0].weight and list(chain[0].state_dict()) == ["weight", "bias"]
    chain[0].backend = chain[1].backend = "torch"
    mixed = chain[1](chain[0](x))
    with pytest.raises(TypeError, match="torch backend"):
        chain[2](mixed)
