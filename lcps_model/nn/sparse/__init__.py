"""Sparse 3-D convolution with the spconv 2.x API: pure-torch gather-GEMM-scatter, spconv on CUDA.

Public API::

    SparseConvTensor(features (N, C) float, indices (N, 4) int32 [batch, i, j, k],
                     spatial_shape [D0, D1, D2], batch_size)
    SubMConv3d / SparseConv3d(in_channels, out_channels, kernel_size, stride=1, padding=0,
                              dilation=1, *, bias=True, indice_key=None, backend="auto")
    SparseInverseConv3d(in_channels, out_channels, kernel_size, indice_key=None, bias=True,
                        *, backend="auto")
    backend_name(device=None) -> "torch" | "spconv"

Weights are ``[C_out, k0, k1, k2, C_in]`` as in spconv 2.x, so checkpoints move between backends.
spconv's options that this network never sets (``groups``, ``algo``, ``fp32_accum``, ``name``;
``grid``, ``voxel_num``, ``benchmark`` of the tensor) are left out.
"""

from lcps_model.nn.sparse.backend import backend_name, spconv_module
from lcps_model.nn.sparse.modules import SparseConv3d, SparseInverseConv3d, SubMConv3d
from lcps_model.nn.sparse.rulebook import Rulebook
from lcps_model.nn.sparse.tensor import SparseConvTensor

__all__ = [
    "Rulebook",
    "SparseConv3d",
    "SparseConvTensor",
    "SparseInverseConv3d",
    "SubMConv3d",
    "backend_name",
    "spconv_module",
]
