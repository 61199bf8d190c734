"""SwiftNet-18 image branch of LCPS (docs/design.md, Network; Orsic et al. 2019, official LCPS ``network/swiftnet.py``).

ResNet-18 encoder -> spatial pyramid pooling on ``layer4`` -> three ladder-style upsampling steps
with lateral 1x1 skips from ``layer3``, ``layer2``, ``layer1`` and a 3x3 blend conv each. The output
lives at ``layer1``'s resolution: stride 2 of the input with the official stem (``conv1`` stride 1,
max-pool stride 2), stride 4 with torchvision's stem (``stem_stride=2``).

Exact sizes for an (h, w) input and stem stride 1 (each stride-2 op maps n -> ceil(n / 2)):
layer1 ceil(h/2), layer2 ceil(h/4), layer3 ceil(h/8), layer4 ceil(h/16) (same for w); e.g.
360 x 640 -> 180 x 320, 90 x 160, 45 x 80, 23 x 40 (the paper's appendix A sizes) and the output is
(S, out_channels, 180, 320). :meth:`SwiftNetResNet18.output_size` computes it.

As the official code, the decoder has three ladder steps and stops at ``layer1`` (the paper's
appendix speaks of four up-sampling layers "to the input size"; docs/design.md (Network, Image stream) and the official code
give stride 2). With the defaults the branch has 11.79 M parameters, 11.18 M of them the encoder
(torchvision's resnet18 without ``fc``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from lcps_model.nn.checkpointing import checkpoint_active, checkpoint_dense
from lcps_model.nn.image.resnet import ResNet18Encoder

# The official SPP uses a smaller BN momentum than the rest of the network (0.024 / 2).
SPP_BN_MOMENTUM = 0.012


def _resize(x: Tensor, size: tuple[int, int]) -> Tensor:
    """Bilinear resize of (S, C, h, w) to (S, C, *size), align_corners=True as the official code."""
    return F.interpolate(x, size=size, mode="bilinear", align_corners=True)


class BNReluConv(nn.Sequential):
    """SwiftNet's pre-activation unit: BatchNorm, ReLU, k x k conv (padding k // 2, no bias)."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3, bn_momentum: float = 0.1):
        super().__init__()
        self.add_module("norm", nn.BatchNorm2d(in_channels, momentum=bn_momentum))
        # In place is safe (it overwrites the fresh BN output, not the unit's input) and saves a
        # full-resolution copy per unit.
        self.add_module("relu", nn.ReLU(inplace=True))
        self.add_module("conv", nn.Conv2d(in_channels, out_channels, kernel_size=kernel_size,
                                          padding=kernel_size // 2, bias=False))


class SpatialPyramidPooling(nn.Module):
    """SwiftNet SPP: 1x1 bottleneck, average pooling to a few grids, 1x1 per level, concat, 1x1 fuse.

    Grid ``g`` pools to ``(g, max(1, round(g * w / h)))`` cells so the cells stay roughly square on
    wide camera images (official ``square_grid=False``).

    Args:
        in_channels: channels of the encoder's last stage (512).
        bottleneck_channels: width after the first 1x1 (``spp_size``, 128 officially).
        out_channels: width after the fuse conv (128).
        grids: pooling grid heights, one level each; official (8, 4, 2).
    """

    def __init__(self, in_channels: int, bottleneck_channels: int, out_channels: int,
                 grids: tuple[int, ...] = (8, 4, 2)):
        super().__init__()
        if not grids or any(g < 1 for g in grids):
            raise ValueError(f"SpatialPyramidPooling.grids must be positive ints; got {grids!r}")
        self.grids = tuple(grids)
        level_channels = bottleneck_channels // len(self.grids)
        if level_channels < 1:
            raise ValueError(f"SpatialPyramidPooling: bottleneck_channels ({bottleneck_channels}) must be "
                             f">= the number of grids ({len(self.grids)})")
        self.bottleneck = BNReluConv(in_channels, bottleneck_channels, 1, SPP_BN_MOMENTUM)
        self.levels = nn.ModuleList(
            BNReluConv(bottleneck_channels, level_channels, 1, SPP_BN_MOMENTUM) for _ in self.grids)
        self.fuse = BNReluConv(bottleneck_channels + level_channels * len(self.grids), out_channels, 1,
                               SPP_BN_MOMENTUM)

    def forward(self, x: Tensor) -> Tensor:
        """(S, in_channels, h, w) -> (S, out_channels, h, w)."""
        size = (x.shape[2], x.shape[3])
        aspect = size[1] / size[0]
        x = self.bottleneck(x)
        pyramid = [x]
        for grid, level in zip(self.grids, self.levels):
            pooled = F.adaptive_avg_pool2d(x, (grid, max(1, round(aspect * grid))))
            pyramid.append(_resize(level(pooled), size))
        stacked = torch.cat(pyramid, dim=1)  # (S, bottleneck + len(grids) * level_channels, h, w)
        return self.fuse(stacked)


class LadderUpsample(nn.Module):
    """One ladder step: 1x1 lateral conv of the skip, upsample the coarse map to it, add, 3x3 blend.

    Odd sizes are handled by resizing to the skip's exact size rather than by a fixed factor 2.
    """

    def __init__(self, channels: int, skip_channels: int, out_channels: int, kernel_size: int = 3):
        super().__init__()
        self.bottleneck = BNReluConv(skip_channels, channels, 1)
        self.blend_conv = BNReluConv(channels, out_channels, kernel_size)

    def forward(self, x: Tensor, skip: Tensor) -> Tensor:
        """x (S, channels, h', w') and skip (S, skip_channels, h, w) -> (S, out_channels, h, w)."""
        skip = self.bottleneck(skip)
        return self.blend_conv(_resize(x, (skip.shape[2], skip.shape[3])) + skip)


def _halve(n: int) -> int:
    """Size after a stride-2 conv / max-pool with the padding used here: ceil(n / 2)."""
    return (n + 1) // 2


class SwiftNetResNet18(nn.Module):
    """SwiftNet-18: ResNet-18 encoder, SPP and a 3-step ladder decoder to ``layer1`` resolution.

    Args:
        out_channels: width of the SPP output, every ladder step and the returned map (128, docs/design.md, Network).
        spp_channels: SPP bottleneck width (official ``spp_size`` 128); each of the
            ``len(spp_grids)`` levels gets ``spp_channels // len(spp_grids)`` channels.
        spp_grids: SPP pooling grid heights (official (8, 4, 2); widths follow the aspect ratio).
        stem_stride: stride of ``conv1``: 1 = official LCPS (output stride 2), 2 = torchvision
            stem (output stride 4, about 4x cheaper).
        blend_kernel: kernel size of each ladder step's blend conv (official 3).
        generator: RNG of the initialisation (None: torch's default generator).
        checkpoint_blocks: in training, recompute the activations of the stem, each residual block,
            the SPP and each ladder step in backward (``lcps_model.nn.checkpointing``).

    Initialisation as the official code: Kaiming-normal (fan_out) convs, BN weight 1 / bias 0; no
    conv has a bias, so ``generator`` determines every parameter. The encoder may then take
    ImageNet weights (``load_resnet18_weights``).
    """

    def __init__(self, out_channels: int = 128, spp_channels: int = 128, spp_grids: tuple[int, ...] = (8, 4, 2),
                 stem_stride: int = 1, blend_kernel: int = 3, generator: torch.Generator | None = None,
                 checkpoint_blocks: bool = False):
        super().__init__()
        self.checkpoint_blocks = bool(checkpoint_blocks)
        if out_channels < 1 or spp_channels < 1 or blend_kernel < 1 or blend_kernel % 2 == 0:
            raise ValueError("SwiftNetResNet18: out_channels and spp_channels must be >= 1 and blend_kernel a "
                             f"positive odd int; got {out_channels}, {spp_channels}, {blend_kernel}")
        self.encoder = ResNet18Encoder(stem_stride, checkpoint_blocks=checkpoint_blocks)
        c1, c2, c3, c4 = self.encoder.stage_channels
        self.spp = SpatialPyramidPooling(c4, spp_channels, out_channels, spp_grids)
        # Coarse to fine: skips from layer3, layer2, layer1.
        self.upsample = nn.ModuleList(
            LadderUpsample(out_channels, skip, out_channels, blend_kernel) for skip in (c3, c2, c1))
        self.out_channels = out_channels
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu", generator=generator)
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    @property
    def output_stride(self) -> int:
        """Nominal stride of the output map w.r.t. the input image (2 official, 4 torchvision stem)."""
        return 2 * self.encoder.stem_stride

    def output_size(self, height: int, width: int) -> tuple[int, int]:
        """Exact (h_out, w_out) of the output for an (height, width) input: ceil(n / 2) per stride-2 op."""
        h, w = _halve(height), _halve(width)  # max-pool
        if self.encoder.stem_stride == 2:
            h, w = _halve(h), _halve(w)
        return h, w

    def forward(self, images: Tensor) -> Tensor:
        """Image features for ACPA / SARA.

        Args:
            images: (S, 3, h, w) float, ImageNet-normalised RGB (``normalize_images``); S = frames
                x cameras, any h, w >= 1.

        Returns:
            (S, out_channels, *self.output_size(h, w)) features, same dtype as ``images``; with
            the default stem that is (S, 128, ceil(h / 2), ceil(w / 2)).
        """
        if images.ndim != 4 or images.shape[1] != 3 or not images.is_floating_point():
            raise ValueError("SwiftNetResNet18 expects (S, 3, h, w) float normalised images; got "
                             f"{tuple(images.shape)} {images.dtype} (use normalize_images on uint8 images)")
        run = checkpoint_dense if self.checkpoint_blocks and checkpoint_active(self) else _plain
        skips = self.encoder(images)
        x = run(self.spp, skips[3])
        for skip, up in zip(skips[2::-1], self.upsample):
            x = run(up, x, skip)
        return x


def _plain(block: nn.Module, *inputs: Tensor) -> Tensor:
    return block(*inputs)
