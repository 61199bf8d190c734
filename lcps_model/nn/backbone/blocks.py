"""Building blocks of the Cylinder3D asymmetric sparse U-Net (official ``Asymm_3d_spconv``).

Kernels are (rho, phi, z). Every block follows the official order conv -> LeakyReLU -> BatchNorm.
Submanifold convs share rulebooks through ``indice_key``; the key includes the kernel shape, since
a rulebook depends on it (the official code reuses one key across 1x3x3 and 3x1x3 kernels, which
spconv 2.x rejects).
"""

from __future__ import annotations

from torch import nn

from lcps_model.nn.sparse import SparseConv3d, SparseConvTensor, SparseInverseConv3d, SubMConv3d

Triple = tuple[int, int, int]


def subm(in_ch: int, out_ch: int, kernel: Triple, key: str) -> SubMConv3d:
    """Bias-free submanifold conv with 'same' padding and rulebook key ``f"{key}_{k0}{k1}{k2}"``."""
    padding = tuple(k // 2 for k in kernel)
    return SubMConv3d(in_ch, out_ch, kernel, stride=1, padding=padding, bias=False,
                      indice_key=f"{key}_{kernel[0]}{kernel[1]}{kernel[2]}")


class ConvActNorm(nn.Module):
    """A sparse conv, then an activation and BatchNorm on its features (official order)."""

    def __init__(self, conv: nn.Module, out_ch: int, act: nn.Module | None = None):
        super().__init__()
        self.conv = conv
        self.act = act if act is not None else nn.LeakyReLU()
        self.norm = nn.BatchNorm1d(out_ch)

    def forward(self, x: SparseConvTensor) -> SparseConvTensor:
        y = self.conv(x)
        return y.replace_feature(self.norm(self.act(y.features)))


class ResContextBlock(nn.Module):
    """Asymmetric residual block at full resolution: (1x3x3 -> 3x1x3) + (3x1x3 -> 1x3x3)."""

    def __init__(self, in_ch: int, out_ch: int, key: str):
        super().__init__()
        self.shortcut = nn.Sequential(ConvActNorm(subm(in_ch, out_ch, (1, 3, 3), key), out_ch),
                                      ConvActNorm(subm(out_ch, out_ch, (3, 1, 3), key), out_ch))
        self.residual = nn.Sequential(ConvActNorm(subm(in_ch, out_ch, (3, 1, 3), key), out_ch),
                                      ConvActNorm(subm(out_ch, out_ch, (1, 3, 3), key), out_ch))

    def forward(self, x: SparseConvTensor) -> SparseConvTensor:
        short = self.shortcut(x)
        res = self.residual(x)
        return res.replace_feature(res.features + short.features)


class ResBlock(nn.Module):
    """Asymmetric residual block followed by a strided sparse conv (the downsampling).

    ``height_pooling=True`` halves all three axes (stride 2); otherwise z is kept (stride 2, 2, 1).
    The pooling conv registers ``key`` so the matching :class:`UpBlock` can invert it.
    """

    def __init__(self, in_ch: int, out_ch: int, height_pooling: bool, key: str):
        super().__init__()
        self.shortcut = nn.Sequential(ConvActNorm(subm(in_ch, out_ch, (3, 1, 3), key), out_ch),
                                      ConvActNorm(subm(out_ch, out_ch, (1, 3, 3), key), out_ch))
        self.residual = nn.Sequential(ConvActNorm(subm(in_ch, out_ch, (1, 3, 3), key), out_ch),
                                      ConvActNorm(subm(out_ch, out_ch, (3, 1, 3), key), out_ch))
        stride = (2, 2, 2) if height_pooling else (2, 2, 1)
        self.pool = SparseConv3d(out_ch, out_ch, 3, stride=stride, padding=1, bias=False, indice_key=key)

    def forward(self, x: SparseConvTensor) -> tuple[SparseConvTensor, SparseConvTensor]:
        """Returns (pooled tensor at the coarser resolution, pre-pooling tensor for the skip)."""
        short = self.shortcut(x)
        res = self.residual(x)
        res = res.replace_feature(res.features + short.features)
        return self.pool(res), res


class UpBlock(nn.Module):
    """3x3x3 conv at the coarse level, inverse sparse conv up to the skip's sites, add the skip,
    then 1x3x3 -> 3x1x3 -> 3x3x3 submanifold convs."""

    def __init__(self, in_ch: int, out_ch: int, key: str, up_key: str):
        super().__init__()
        self.pre = ConvActNorm(subm(in_ch, out_ch, (3, 3, 3), f"{key}_pre"), out_ch)
        self.up = SparseInverseConv3d(out_ch, out_ch, 3, indice_key=up_key, bias=False)
        self.post = nn.Sequential(ConvActNorm(subm(out_ch, out_ch, (1, 3, 3), key), out_ch),
                                  ConvActNorm(subm(out_ch, out_ch, (3, 1, 3), key), out_ch),
                                  ConvActNorm(subm(out_ch, out_ch, (3, 3, 3), key), out_ch))

    def forward(self, x: SparseConvTensor, skip: SparseConvTensor) -> SparseConvTensor:
        up = self.up(self.pre(x))
        return self.post(up.replace_feature(up.features + skip.features))


class ReconBlock(nn.Module):
    """Dimension-decomposition reconstruction: sigmoid gates from 3x1x1, 1x3x1 and 1x1x3 convs,
    summed, multiply the input features."""

    def __init__(self, in_ch: int, out_ch: int, key: str):
        super().__init__()
        self.gates = nn.ModuleList(
            ConvActNorm(subm(in_ch, out_ch, k, key), out_ch, act=nn.Identity())
            for k in ((3, 1, 1), (1, 3, 1), (1, 1, 3))
        )

    def forward(self, x: SparseConvTensor) -> SparseConvTensor:
        # Official order here is conv -> BN -> sigmoid, so the gate is applied after the norm.
        gate = sum(g(x).features.sigmoid() for g in self.gates)
        return x.replace_feature(gate * x.features)
