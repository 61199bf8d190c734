"""ResNet-18 encoder with torchvision's module and parameter names (torchvision is not a dependency).

Names match ``torchvision.models.resnet18`` exactly (``conv1``, ``bn1``, ``layer1``..``layer4`` of
``BasicBlock`` with ``conv1/bn1/conv2/bn2/downsample.0/downsample.1``), so an ImageNet state dict
saved from torchvision loads key for key (see :mod:`lcps_model.nn.image.weights`). There is no ``fc``:
the classifier is never used here.
"""

from __future__ import annotations

from torch import Tensor, nn

from lcps_model.nn.checkpointing import checkpoint_active, checkpoint_dense

RESNET18_BLOCKS: tuple[int, int, int, int] = (2, 2, 2, 2)
RESNET18_WIDTHS: tuple[int, int, int, int] = (64, 128, 256, 512)


def conv3x3(in_channels: int, out_channels: int, stride: int = 1) -> nn.Conv2d:
    """3x3 convolution, padding 1, no bias (as torchvision)."""
    return nn.Conv2d(in_channels, out_channels, kernel_size=3, stride=stride, padding=1, bias=False)


class BasicBlock(nn.Module):
    """torchvision's ResNet ``BasicBlock`` (two 3x3 convs and an identity / 1x1 shortcut)."""

    def __init__(self, in_channels: int, channels: int, stride: int = 1):
        super().__init__()
        self.conv1 = conv3x3(in_channels, channels, stride)
        self.bn1 = nn.BatchNorm2d(channels)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = conv3x3(channels, channels)
        self.bn2 = nn.BatchNorm2d(channels)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_channels != channels:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_channels, channels, kernel_size=1, stride=stride, bias=False),
                nn.BatchNorm2d(channels),
            )

    def forward(self, x: Tensor) -> Tensor:
        """(S, C_in, h, w) -> (S, C, ceil(h / stride), ceil(w / stride)), as torchvision."""
        shortcut = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + shortcut)


def _make_stage(in_channels: int, channels: int, blocks: int, stride: int) -> nn.Sequential:
    layers = [BasicBlock(in_channels, channels, stride)]
    layers += [BasicBlock(channels, channels) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


class ResNet18Encoder(nn.Module):
    """ResNet-18 stem and four stages; returns one feature map per stage.

    Args:
        stem_stride: stride of the 7x7 ``conv1``: 2 is torchvision / ImageNet, 1 is the official
            LCPS SwiftNet (so ``layer1`` sits at stride 2 of the input). The stride is not a
            parameter, so ImageNet weights load either way.
        checkpoint_blocks: in training, recompute the stem's and each residual block's
            activations in backward (``lcps_model.nn.checkpointing``).

    Strides of the outputs w.r.t. the input: ``layer1`` 2 * s, ``layer2`` 4 * s, ``layer3`` 8 * s,
    ``layer4`` 16 * s with ``s = stem_stride``; every stride-2 step maps a size n to ceil(n / 2).
    """

    def __init__(self, stem_stride: int = 1, checkpoint_blocks: bool = False):
        super().__init__()
        self.checkpoint_blocks = bool(checkpoint_blocks)
        if stem_stride not in (1, 2):
            raise ValueError(f"ResNet18Encoder.stem_stride must be 1 (official LCPS) or 2 (torchvision); "
                             f"got {stem_stride!r}")
        self.stem_stride = stem_stride
        self.conv1 = nn.Conv2d(3, 64, kernel_size=7, stride=stem_stride, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        in_ch = 64
        for i, (blocks, width) in enumerate(zip(RESNET18_BLOCKS, RESNET18_WIDTHS)):
            self.add_module(f"layer{i + 1}", _make_stage(in_ch, width, blocks, stride=1 if i == 0 else 2))
            in_ch = width
        self.stage_channels: tuple[int, int, int, int] = RESNET18_WIDTHS

    def stages(self) -> tuple[nn.Sequential, nn.Sequential, nn.Sequential, nn.Sequential]:
        """``(layer1, layer2, layer3, layer4)``."""
        return (self.layer1, self.layer2, self.layer3, self.layer4)

    def forward(self, images: Tensor) -> list[Tensor]:
        """Encode normalised images.

        The official SwiftNet / LCPS blocks return ``(relu, out)`` and take ``out`` as the skip,
        but their in-place ReLU makes both the same activated tensor; the skips here are therefore
        plainly the (activated) stage outputs.

        Args:
            images: (S, 3, h, w) float32, ImageNet-normalised RGB (see ``normalize_images``).

        Returns:
            The four stage outputs, (S, 64 / 128 / 256 / 512, h_i, w_i) at the strides above.
        """
        if not (self.checkpoint_blocks and checkpoint_active(self)):
            x = self._stem(images)
            skips: list[Tensor] = []
            for stage in self.stages():
                x = stage(x)
                skips.append(x)
            return skips
        x = checkpoint_dense(self, images, fn=self._stem)
        skips = []
        for stage in self.stages():
            for block in stage:
                x = checkpoint_dense(block, x)
            skips.append(x)
        return skips

    def _stem(self, images: Tensor) -> Tensor:
        return self.maxpool(self.relu(self.bn1(self.conv1(images))))
