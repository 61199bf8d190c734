"""The centre head: the official BEV U-Net over the pooled (rho, phi) map (docs/design.md, "Heads").

Official ``BEV_Unet(128)`` (Panoptic-PolarNet lineage), widths (inc, down1, down2, down3) =
(128, 128, 256, 512) and a 32-channel last up block:

* ``inc``: BatchNorm2d of the input, then a circular double conv;
* a circular double conv is twice [pad phi circularly by 1 -> Conv2d 3x3 with bias, rho padded
  with zeros -> BN -> LeakyReLU(0.01)];
* ``down1..3``: MaxPool2d(2) (floor) -> double conv;
* ``up2, up3, up4``: bilinear x2 (align_corners=True) -> zero-pad to the skip's size (floor half
  first) -> cat(skip, up) -> double conv -> DropBlock (training only);
* output: 1x1 conv -> 1 channel, raw regression (no sigmoid).

At nuScenes size this is 8,054,497 parameters.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from lcps_model.nn.heads import PolarConv2d


class DropBlock2d(nn.Module):
    """DropBlock (Ghiasi et al. 2018) as the ``dropblock`` package's ``DropBlock2D``: identity in eval.

    In training, block centres are drawn with probability ``drop_prob / block_size**2`` per cell
    (torch's global RNG, like dropout, so checkpoints that save it resume exactly), each centre
    zeroes a ``block_size`` square in every channel, and the rest is rescaled by
    ``cells / kept cells``.
    """

    def __init__(self, drop_prob: float, block_size: int):
        super().__init__()
        if not 0.0 <= drop_prob < 1.0 or block_size < 1:
            raise ValueError(f"DropBlock2d: drop_prob must lie in [0, 1) and block_size be >= 1; got {drop_prob}, "
                             f"{block_size}")
        self.drop_prob = float(drop_prob)
        self.block_size = int(block_size)

    def forward(self, x: Tensor) -> Tensor:
        """(B, C, H, W) -> same shape."""
        if not self.training or self.drop_prob == 0.0:
            return x
        gamma = self.drop_prob / (self.block_size ** 2)
        centres = (torch.rand((x.shape[0], 1, *x.shape[2:]), device=x.device) < gamma).to(x.dtype)
        dropped = F.max_pool2d(centres, kernel_size=self.block_size, stride=1, padding=self.block_size // 2)
        if self.block_size % 2 == 0:
            dropped = dropped[:, :, :-1, :-1]
        keep = 1.0 - dropped  # (B, 1, H, W)
        return x * keep * (keep.numel() / keep.sum().clamp_min(1.0))

    def extra_repr(self) -> str:
        return f"drop_prob={self.drop_prob}, block_size={self.block_size}"


class DoubleConv(nn.Module):
    """Twice [circular 3x3 conv with bias -> BatchNorm2d -> LeakyReLU(0.01)] on (B, C, R, P)."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.conv1 = PolarConv2d(in_channels, out_channels, 3, bias=True)
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.conv2 = PolarConv2d(out_channels, out_channels, 3, bias=True)
        self.bn2 = nn.BatchNorm2d(out_channels)

    def forward(self, x: Tensor) -> Tensor:
        x = F.leaky_relu(self.bn1(self.conv1(x)), 0.01)
        return F.leaky_relu(self.bn2(self.conv2(x)), 0.01)


def _up_to(x: Tensor, skip: Tensor) -> Tensor:
    """Bilinear x2 (align_corners=True), zero-padded to ``skip``'s (H, W), floor half first."""
    x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)
    dy = skip.shape[2] - x.shape[2]
    dx = skip.shape[3] - x.shape[3]
    return F.pad(x, (dx // 2, dx - dx // 2, dy // 2, dy - dy // 2))


class BevUNet(nn.Module):
    """BEV U-Net centre head (module docstring).

    Args:
        in_channels: width of the pooled BEV map (128 official).
        channels: (inc, down1, down2, down3) widths (official 128, 128, 256, 512).
        center_channels: width of the last up block (official 32).
        dropblock_prob, dropblock_size: DropBlock after each up block in training (official 0.5, 7).
    """

    def __init__(self, in_channels: int, channels: tuple[int, int, int, int] = (128, 128, 256, 512),
                 center_channels: int = 32, dropblock_prob: float = 0.5, dropblock_size: int = 7):
        super().__init__()
        c_in, c1, c2, c3 = channels
        self.inc_norm = nn.BatchNorm2d(in_channels)
        self.inc = DoubleConv(in_channels, c_in)
        self.down1 = DoubleConv(c_in, c1)
        self.down2 = DoubleConv(c1, c2)
        self.down3 = DoubleConv(c2, c3)
        self.up2 = DoubleConv(c3 + c2, c2)
        self.up3 = DoubleConv(c2 + c1, c1)
        self.up4 = DoubleConv(c1 + c_in, center_channels)
        self.dropblock = DropBlock2d(dropblock_prob, dropblock_size)
        self.out = nn.Conv2d(center_channels, 1, 1)

    def forward(self, bev: Tensor) -> Tensor:
        """(B, in_channels, R, P) float32 -> (B, 1, R, P) float32 centre regression."""
        x1 = self.inc(self.inc_norm(bev))
        x2 = self.down1(F.max_pool2d(x1, 2))
        x3 = self.down2(F.max_pool2d(x2, 2))
        x4 = self.down3(F.max_pool2d(x3, 2))
        x = self.dropblock(self.up2(torch.cat((x3, _up_to(x4, x3)), dim=1)))
        x = self.dropblock(self.up3(torch.cat((x2, _up_to(x, x2)), dim=1)))
        x = self.dropblock(self.up4(torch.cat((x1, _up_to(x, x1)), dim=1)))
        return self.out(x)
