"""uint8 camera images -> ImageNet-normalised float32 network input (torchvision's statistics)."""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from torch import Tensor

# torchvision's ImageNet statistics, RGB order, for values scaled to [0, 1].
IMAGENET_MEAN_RGB: tuple[float, float, float] = (0.485, 0.456, 0.406)
IMAGENET_STD_RGB: tuple[float, float, float] = (0.229, 0.224, 0.225)


def normalize_images(images: Tensor | np.ndarray, *, layout: Literal["NCHW", "NHWC"],
                     channel_order: Literal["RGB", "BGR"] = "RGB") -> Tensor:
    """Scale uint8 images to [0, 1] and standardise them with the ImageNet mean / std.

    The layout is a required argument because (S, 3, h, w) and (S, h, w, 3) cannot be told apart
    from the shape when h or w is 3. OpenCV decodes to BGR: pass ``channel_order="BGR"`` for
    ``cv2.imdecode`` output and the channels are reordered to RGB here.

    Args:
        images: (S, 3, h, w) if ``layout == "NCHW"`` or (S, h, w, 3) if ``"NHWC"``, uint8,
            a torch tensor (any device) or a numpy array.
        layout: memory layout of ``images``.
        channel_order: colour order of the last / channel axis of ``images``.

    Returns:
        (S, 3, h, w) float32 contiguous, RGB, ``(x / 255 - mean) / std``, on ``images``' device.

    Raises:
        ValueError: on a wrong dtype, rank, channel count, layout or channel order.
    """
    if layout not in ("NCHW", "NHWC"):
        raise ValueError(f"normalize_images: layout must be 'NCHW' or 'NHWC'; got {layout!r}")
    if channel_order not in ("RGB", "BGR"):
        raise ValueError(f"normalize_images: channel_order must be 'RGB' or 'BGR'; got {channel_order!r}")
    x = torch.from_numpy(np.ascontiguousarray(images)) if isinstance(images, np.ndarray) else images
    if x.dtype != torch.uint8 or x.ndim != 4:
        raise ValueError(f"normalize_images expects a 4-D uint8 image stack ({layout}); got "
                         f"{tuple(x.shape)} {x.dtype}")
    if layout == "NHWC":
        x = x.permute(0, 3, 1, 2)  # (S, 3, h, w)
    if x.shape[1] != 3:
        raise ValueError(f"normalize_images: expected 3 colour channels with layout {layout}; got shape "
                         f"{tuple(images.shape)}")
    if channel_order == "BGR":
        x = x.flip(1)
    mean = torch.tensor(IMAGENET_MEAN_RGB, dtype=torch.float32, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD_RGB, dtype=torch.float32, device=x.device).view(1, 3, 1, 1)
    return ((x.to(torch.float32) / 255.0 - mean) / std).contiguous()
