"""SubMConv3d, SparseConv3d, SparseInverseConv3d with spconv 2.x names, arguments and weights.

Parameters are ``weight`` of shape ``[C_out, k0, k1, k2, C_in]`` and ``bias`` ``[C_out]`` (or None),
so state dicts load unchanged into spconv 2.x modules and back. ``backend="auto"`` runs spconv for
CUDA inputs when it imports and the pure-torch gather-GEMM-scatter otherwise; the result is always
this package's :class:`SparseConvTensor` (converted at the module boundary).
"""

from __future__ import annotations

import math
from typing import Any, Optional, Sequence, Union

import torch
from torch import nn
from torch.profiler import record_function

from lcps_model.nn.sparse.autocast import autocast_dtype
from lcps_model.nn.sparse.backend import BACKENDS, resolve_backend, spconv_module
from lcps_model.nn.sparse.function import sparse_conv_features
from lcps_model.nn.sparse.rulebook import Rulebook, build_conv_rulebook, build_subm_rulebook
from lcps_model.nn.sparse.tensor import SparseConvTensor

IntOr3 = Union[int, Sequence[int]]


def _triple(name: str, value: IntOr3, minimum: int) -> tuple[int, int, int]:
    vals = (value,) * 3 if isinstance(value, int) else tuple(value)
    if len(vals) != 3 or not all(isinstance(v, int) and v >= minimum for v in vals):
        raise ValueError(f"{name} must be an int or 3 ints >= {minimum}, got {value!r}")
    return vals  # type: ignore[return-value]


class _SparseConvBase(nn.Module):
    def __init__(self, kind: str, in_channels: int, out_channels: int, kernel_size: IntOr3,
                 stride: IntOr3, padding: IntOr3, dilation: IntOr3, bias: bool,
                 indice_key: Optional[str], backend: str, device: Any, dtype: Optional[torch.dtype]):
        super().__init__()
        if backend not in BACKENDS:
            raise ValueError(f"unknown sparse backend {backend!r}; expected one of {BACKENDS}")
        self.kind = kind
        self.in_channels, self.out_channels = int(in_channels), int(out_channels)
        self.kernel_size = _triple("kernel_size", kernel_size, 1)
        self.stride = _triple("stride", stride, 1)
        self.padding = _triple("padding", padding, 0)
        self.dilation = _triple("dilation", dilation, 1)
        self.subm, self.inverse = kind == "subm", kind == "inverse"
        self.indice_key = indice_key
        self.backend = backend
        if self.subm and any(k % 2 == 0 for k in self.kernel_size):
            raise ValueError(f"SubMConv3d needs odd kernel sizes (a centred kernel), got {self.kernel_size}")
        if self.subm and self.stride != (1, 1, 1):
            raise ValueError(f"SubMConv3d keeps its input sites, so stride must be 1, got {self.stride}")
        if self.inverse and indice_key is None:
            raise ValueError("SparseInverseConv3d needs the indice_key of the SparseConv3d it inverts")
        self.conv1x1 = (math.prod(self.kernel_size) == 1 and not self.inverse
                        and (self.subm or self.stride == (1, 1, 1)))
        if self.conv1x1 and not self.subm and self.padding != (0, 0, 0):
            raise ValueError(f"padding must be 0 for a 1x1x1 conv with stride 1, got {self.padding}")
        factory = {"device": device, "dtype": dtype}
        self.weight = nn.Parameter(torch.empty(self.out_channels, *self.kernel_size, self.in_channels, **factory))
        self.bias = nn.Parameter(torch.empty(self.out_channels, **factory)) if bias else None
        self.reset_parameters()

    def reset_parameters(self, generator: Optional[torch.Generator] = None) -> None:
        """spconv/torch default init: U(-1/sqrt(fan_in), 1/sqrt(fan_in)), fan_in = C_in * k0 k1 k2.

        Args:
            generator: explicit RNG; None uses torch's default generator like every nn module.
        """
        bound = 1.0 / math.sqrt(self.in_channels * math.prod(self.kernel_size))
        with torch.no_grad():
            self.weight.uniform_(-bound, bound, generator=generator)
            if self.bias is not None:
                self.bias.uniform_(-bound, bound, generator=generator)

    def extra_repr(self) -> str:
        return (f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, "
                f"stride={self.stride}, padding={self.padding}, dilation={self.dilation}, "
                f"bias={self.bias is not None}, indice_key={self.indice_key!r}, backend={self.backend!r}")

    def forward(self, x: SparseConvTensor) -> SparseConvTensor:
        """Convolve ``x`` (features (N, in_channels), float32/float64 matching ``weight``).

        Returns a SparseConvTensor with (N_out, out_channels) features; its ``indice_dict`` is a
        copy of the input's plus this layer's rulebook under ``indice_key`` (spconv semantics).
        """
        if not isinstance(x, SparseConvTensor):
            raise TypeError(f"{type(self).__name__} expects a lcps_model.nn.sparse.SparseConvTensor, "
                            f"got {type(x).__name__}")
        feats = x.features
        if feats.shape[1] != self.in_channels:
            raise ValueError(f"{type(self).__name__} expects {self.in_channels} input channels, got "
                             f"features of shape {tuple(feats.shape)}")
        weight, bias = self.weight, self.bias
        low = autocast_dtype(feats.device)
        if low is not None and feats.dtype.is_floating_point:
            # Under autocast both operands run in its dtype (weights stay float32 parameters; the
            # casts are differentiable), as torch's own convolutions do (docs/training.md, Precision).
            feats, weight = feats.to(low), weight.to(low)
            bias = None if bias is None else bias.to(low)
        elif feats.dtype != weight.dtype or feats.device != weight.device:
            raise TypeError(f"{type(self).__name__}: features are {feats.dtype} on {feats.device} but "
                            f"weight is {self.weight.dtype} on {self.weight.device}; call "
                            "module.to(features) or cast the features")
        if resolve_backend(self.backend, feats.device) == "spconv":
            return self._forward_spconv(x.replace_feature(feats) if feats is not x.features else x, weight, bias)
        if self.conv1x1:
            out = torch.mm(feats, weight.reshape(self.out_channels, self.in_channels).t())
            return x.replace_feature(out + bias if bias is not None else out)
        with record_function("lcps_rulebook@" + "x".join(str(d) for d in x.spatial_shape)):
            rulebook, indice_dict = self._rulebook(x)
        out = sparse_conv_features(feats, weight, rulebook, rulebook.out_indices.shape[0])
        if bias is not None:
            out = out + bias
        return SparseConvTensor._trusted(out, rulebook.out_indices, rulebook.out_spatial_shape,
                                         x.batch_size, indice_dict)

    def rulebook(self, x: SparseConvTensor) -> Optional[Rulebook]:
        """The torch-backend rulebook this layer uses on ``x`` (cached under its key, or built),
        for counting sites and pairs; None for 1x1x1 convs, which need none. ``x`` is not changed."""
        if self.conv1x1:
            return None
        return self._rulebook(x)[0]

    def _cached(self, x: SparseConvTensor) -> Optional[Rulebook]:
        data = x.find_indice_pair(self.indice_key)
        if data is not None and not isinstance(data, Rulebook):
            raise TypeError(f"indice_key {self.indice_key!r} holds a {type(data).__name__} (from the "
                            "spconv backend); do not mix backends within one network pass")
        return data

    def _rulebook(self, x: SparseConvTensor) -> tuple[Rulebook, dict]:
        data = self._cached(x)
        where = f"{type(self).__name__}(indice_key={self.indice_key!r})"
        shape = tuple(x.spatial_shape)
        n_sites = x.indices.shape[0]
        if self.inverse:
            if data is None:
                raise ValueError(f"{where}: no rulebook under this key; available keys "
                                 f"{sorted(x.indice_dict)}; run the SparseConv3d with this key first")
            if data.is_subm:
                raise ValueError(f"{where}: the key belongs to a SubMConv3d; inverse conv needs the key "
                                 "of a SparseConv3d")
            if data.kernel_size != self.kernel_size:
                raise ValueError(f"{where}: kernel_size {self.kernel_size} differs from the paired "
                                 f"SparseConv3d's {data.kernel_size}")
            if shape != data.out_spatial_shape or n_sites != data.out_indices.shape[0]:
                raise ValueError(f"{where}: input has spatial_shape {list(shape)} and {n_sites} sites but "
                                 f"the paired SparseConv3d produced {list(data.out_spatial_shape)} and "
                                 f"{data.out_indices.shape[0]}")
            return data.transposed(), dict(x.indice_dict)
        if data is not None and not self.subm and not data.is_subm and data.indices is x.indices and \
                (data.kernel_size, data.stride, data.padding, data.dilation) == \
                (self.kernel_size, self.stride, self.padding, self.dilation):
            # This very conv on these very sites again: an activation-checkpoint recomputation
            # (lcps_model.nn.checkpointing) that was handed the first pass's rulebooks.
            return data, dict(x.indice_dict)
        if data is not None:
            if not self.subm or not data.is_subm:
                raise ValueError(f"{where}: key already used in this tensor; only SubMConv3d layers may "
                                 "share a key (with each other); give each SparseConv3d a unique key")
            if (data.kernel_size, data.dilation) != (self.kernel_size, self.dilation):
                raise ValueError(f"{where}: subm layers sharing a key need the same kernel_size and "
                                 f"dilation; cached {data.kernel_size}/{data.dilation}, this layer "
                                 f"{self.kernel_size}/{self.dilation}; use a distinct key")
            if shape != data.spatial_shape or n_sites != data.indices.shape[0]:
                raise ValueError(f"{where}: cached rulebook is for spatial_shape "
                                 f"{list(data.spatial_shape)} with {data.indices.shape[0]} sites, input "
                                 f"has {list(shape)} with {n_sites}")
            return data, dict(x.indice_dict)
        # Rulebooks of the same sites under other keys (spconv rebuilds these per key; reusing them
        # gives the same pairs): the sites are then known unique, their lookup table exists, and an
        # equal or larger submanifold kernel already holds this kernel's pairs.
        same_sites = [r for r in x.indice_dict.values() if isinstance(r, Rulebook)
                      and r.indices is x.indices and r.spatial_shape == shape]
        if self.subm:
            rulebook = _reuse_subm(same_sites, self.kernel_size, self.dilation)
            if rulebook is None:
                lookup = next((r.lookup for r in same_sites if r.lookup is not None), None)
                rulebook = build_subm_rulebook(x.indices, shape, x.batch_size, self.kernel_size, self.dilation,
                                               lookup=lookup)
        else:
            checked = bool(same_sites) or any(isinstance(r, Rulebook) and r.out_indices is x.indices
                                              for r in x.indice_dict.values())
            rulebook = build_conv_rulebook(x.indices, shape, x.batch_size, self.kernel_size, self.stride,
                                           self.padding, self.dilation, check_unique=not checked)
        indice_dict = dict(x.indice_dict)
        if self.indice_key is not None:
            indice_dict[self.indice_key] = rulebook
        return rulebook, indice_dict

    def _forward_spconv(self, x: SparseConvTensor, weight: torch.Tensor,
                        bias: Optional[torch.Tensor]) -> SparseConvTensor:
        sp = spconv_module()
        mod = self.__dict__.get("_spconv_impl")
        if isinstance(x.find_indice_pair(self.indice_key), Rulebook):
            raise TypeError(f"indice_key {self.indice_key!r} holds a rulebook of the torch backend; do "
                            "not mix backends within one network pass")
        if mod is None:
            common = {"bias": self.bias is not None, "indice_key": self.indice_key}
            if self.inverse:
                mod = sp.SparseInverseConv3d(self.in_channels, self.out_channels, list(self.kernel_size), **common)
            else:
                cls = sp.SubMConv3d if self.subm else sp.SparseConv3d
                mod = cls(self.in_channels, self.out_channels, list(self.kernel_size), list(self.stride),
                          list(self.padding), list(self.dilation), **common)
            # Kept out of _modules so state_dict/parameters() see only this module's weight and bias.
            object.__setattr__(self, "_spconv_impl", mod)
        mod.train(self.training)
        sx = sp.SparseConvTensor(x.features, x.indices, list(x.spatial_shape), x.batch_size,
                                 indice_dict=x.indice_dict)
        device_type = x.features.device.type
        # spconv's own autocast hook casts to float16 whatever autocast's dtype: it runs with
        # autocast off on operands already cast by forward (features, weight and bias of one dtype).
        with torch.autocast(device_type, enabled=False):
            if weight is self.weight:
                mod.weight, mod.bias = self.weight, self.bias
                sy = mod(sx)
            else:  # the cast copies are plain tensors, not Parameters: pass them functionally
                params = {"weight": weight} if bias is None else {"weight": weight, "bias": bias}
                sy = torch.func.functional_call(mod, params, (sx,))
        return SparseConvTensor._trusted(sy.features, sy.indices, sy.spatial_shape, sy.batch_size,
                                         sy.indice_dict)


def _reuse_subm(same_sites: list[Rulebook], kernel_size: tuple[int, int, int],
                dilation: tuple[int, int, int]) -> Optional[Rulebook]:
    """A submanifold rulebook for ``kernel_size`` taken from rulebooks of the same sites: an equal
    one as is, else one cut down from a larger kernel with the same dilation; None if neither."""
    subm = [r for r in same_sites if r.is_subm and r.dilation == dilation]
    for r in subm:
        if r.kernel_size == kernel_size:
            return r
    for r in subm:
        if all(k <= m for k, m in zip(kernel_size, r.kernel_size)):
            return r.restricted(kernel_size)
    return None


class SubMConv3d(_SparseConvBase):
    """Submanifold 3-D conv: output sites = input sites (same row order); ``padding`` is ignored as
    in spconv (the kernel is centred). Layers with the same ``indice_key`` reuse one rulebook."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: IntOr3, stride: IntOr3 = 1,
                 padding: IntOr3 = 0, dilation: IntOr3 = 1, *, bias: bool = True,
                 indice_key: Optional[str] = None, backend: str = "auto", device: Any = None,
                 dtype: Optional[torch.dtype] = None):
        super().__init__("subm", in_channels, out_channels, kernel_size, stride, padding, dilation,
                         bias, indice_key, backend, device, dtype)


class SparseConv3d(_SparseConvBase):
    """Regular sparse 3-D conv: output sites are the dense conv's output sites that receive at least
    one active input, sorted by (batch, i, j, k). ``indice_key`` stores the rulebook for a
    :class:`SparseInverseConv3d`."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: IntOr3, stride: IntOr3 = 1,
                 padding: IntOr3 = 0, dilation: IntOr3 = 1, *, bias: bool = True,
                 indice_key: Optional[str] = None, backend: str = "auto", device: Any = None,
                 dtype: Optional[torch.dtype] = None):
        super().__init__("conv", in_channels, out_channels, kernel_size, stride, padding, dilation,
                         bias, indice_key, backend, device, dtype)


class SparseInverseConv3d(_SparseConvBase):
    """Inverse of the SparseConv3d that stored ``indice_key``: outputs at exactly that conv's input
    sites (same row order), using its pairs transposed; ``kernel_size`` must match it."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: IntOr3,
                 indice_key: Optional[str] = None, bias: bool = True, *, backend: str = "auto",
                 device: Any = None, dtype: Optional[torch.dtype] = None):
        super().__init__("inverse", in_channels, out_channels, kernel_size, 1, 0, 1, bias, indice_key,
                         backend, device, dtype)
