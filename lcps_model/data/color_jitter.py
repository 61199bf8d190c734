"""Brightness / contrast / saturation jitter of the camera images (docs/design.md, Training).

The official SemanticKITTI loader passes each of its two PIL images through
``RandomApply([ColorJitter(0.4, 0.4, 0.4)], p=0.5)``: per image, with probability 0.5, three factors
are drawn uniformly from [0.6, 1.4] and the three adjustments run in a random order. On a PIL image
torchvision's adjustments are PIL's ``ImageEnhance`` blends, which this module computes on uint8
tensors (no torchvision, no PIL):

- grey level ``L = (19595 R + 38470 G + 7471 B + 32768) >> 16`` (PIL's RGB -> "L");
- brightness f: ``blend(0, img, f)``;
- contrast f: ``blend(m, img, f)`` with m = round-half-up of the mean of L over the image;
- saturation f: ``blend(L, img, f)`` per pixel;
- ``blend(a, b, f) = a + f (b - a)``, truncated to an integer (PIL's cast), clipped to [0, 255]
  (for f outside [0, 1] the value is first rounded to float32, as PIL does).

Each op reads the output of the previous one, so the order matters; it is a uniformly random
permutation (torchvision's ``randperm``), drawn with the factors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

JITTER_DRAWS = 7
"""Uniform numbers drawn per camera slot: apply?, three factors, three sort keys of the op order."""

OPS: tuple[str, ...] = ("brightness", "contrast", "saturation")
"""The adjustments, in the index order of the draws."""


@dataclass(frozen=True)
class ColorJitterConfig:
    """Colour jitter of each training image.

    Attributes:
        prob: probability that an image is jittered (each image of a frame on its own draw);
            0 disables the jitter (the default; the SemanticKITTI presets: 0.5, official).
        brightness, contrast, saturation: strength s: the factor is uniform in [max(0, 1 - s), 1 + s]
            (official 0.4 each); 0 leaves that adjustment out (factor 1).
    """

    prob: float = 0.0
    brightness: float = 0.4
    contrast: float = 0.4
    saturation: float = 0.4

    def __post_init__(self) -> None:
        if not 0.0 <= self.prob <= 1.0:
            raise ValueError(f"ColorJitterConfig.prob={self.prob} is not a probability in [0, 1].")
        for name in OPS:
            if getattr(self, name) < 0:
                raise ValueError(f"ColorJitterConfig.{name}={getattr(self, name)} must be >= 0.")

    def factor(self, op: str, u: float) -> float:
        """The factor of ``op`` for a uniform number ``u`` in [0, 1)."""
        s = getattr(self, op)
        lo, hi = max(0.0, 1.0 - s), 1.0 + s
        return lo + u * (hi - lo)


def grey(image: torch.Tensor) -> torch.Tensor:
    """PIL's RGB -> "L" grey level.

    Args:
        image: (3, h, w) RGB, uint8 or integer valued.

    Returns:
        (h, w) int32 in 0..255.
    """
    rgb = image.to(torch.int32)  # 255 * 65536 fits: no int64 needed
    return (19595 * rgb[0] + 38470 * rgb[1] + 7471 * rgb[2] + 32768) >> 16


def blend_table(factor: float) -> torch.Tensor:
    """``blend(base, value, factor)`` for every uint8 pair, as PIL's ``Image.blend(base, image, factor)``.

    ``base + factor * (value - base)`` in double precision, truncated to an integer; for a factor
    outside [0, 1] (PIL's extrapolation branch) first rounded to float32 and clipped to [0, 255].

    Returns:
        (256, 256) uint8, indexed [base, value].
    """
    levels = torch.arange(256, dtype=torch.float64)
    value = levels[:, None] + factor * (levels[None, :] - levels[:, None])
    if not 0.0 <= factor <= 1.0:
        value = value.to(torch.float32).clamp(0.0, 255.0)
    return value.trunc().to(torch.uint8)


def blend(base: torch.Tensor, image: torch.Tensor, factor: float) -> torch.Tensor:
    """PIL's blend of ``image`` towards ``base`` (:func:`blend_table`), per element.

    Args:
        base: broadcastable to ``image``, integer valued 0..255.
        image: (3, h, w) uint8.
        factor: blend factor; 1 returns ``image``, 0 returns ``base``.

    Returns:
        (3, h, w) uint8.
    """
    # A table lookup is exact and an order of magnitude faster than float arithmetic per pixel;
    # numpy indexes with the uint8 arrays themselves (torch would need int64 copies first).
    table = blend_table(factor).numpy()
    out = table[base.to(torch.uint8).expand_as(image).numpy(), image.numpy()]
    return torch.from_numpy(np.ascontiguousarray(out))


def adjust(image: torch.Tensor, op: str, factor: float) -> torch.Tensor:
    """One adjustment of one image.

    Args:
        image: (3, h, w) uint8 RGB.
        op: one of :data:`OPS`.
        factor: 1 leaves the image unchanged.

    Returns:
        (3, h, w) uint8.
    """
    if op == "brightness":
        return torch.from_numpy(blend_table(factor)[0].numpy()[image.numpy()])
    if op == "contrast":
        mean = int(float(grey(image).to(torch.float64).mean()) + 0.5)
        return torch.from_numpy(blend_table(factor)[mean].numpy()[image.numpy()])
    if op == "saturation":
        return blend(grey(image).unsqueeze(0), image, factor)
    raise ValueError(f"unknown colour adjustment {op!r}; expected one of {OPS}.")


def jitter_image(image: torch.Tensor, cfg: ColorJitterConfig, draws: torch.Tensor) -> torch.Tensor:
    """Jitter one image with given uniform numbers.

    Args:
        image: (3, h, w) uint8 RGB.
        cfg: strengths and probability.
        draws: (JITTER_DRAWS,) float64 uniform in [0, 1): draws[0] < prob applies the jitter,
            draws[1:4] are the brightness / contrast / saturation factors' numbers, the order of the
            ops is the argsort of draws[4:7].

    Returns:
        (3, h, w) uint8; ``image`` itself when the jitter is not applied.
    """
    if not float(draws[0]) < cfg.prob:
        return image
    for k in torch.argsort(draws[4:7]).tolist():
        factor = cfg.factor(OPS[k], float(draws[1 + k]))
        if factor != 1.0:
            image = adjust(image, OPS[k], factor)
    return image


def apply_color_jitter(images: torch.Tensor, valid: torch.Tensor, cfg: ColorJitterConfig, draws: torch.Tensor) -> torch.Tensor:
    """Jitter every present camera's image on its own draws.

    Args:
        images: (K, 3, h, w) uint8 stored images.
        valid: (K,) bool, the frame has camera k (absent slots hold zeros and are left alone).
        cfg: strengths and probability.
        draws: (K, JITTER_DRAWS) float64 uniform numbers.

    Returns:
        (K, 3, h, w) uint8, a new tensor.
    """
    if draws.shape != (images.shape[0], JITTER_DRAWS):
        raise ValueError(f"colour jitter: draws of shape {tuple(draws.shape)} for {images.shape[0]} images; "
                         f"expected ({images.shape[0]}, {JITTER_DRAWS}).")
    return torch.stack([jitter_image(img, cfg, d) if bool(ok) else img for img, ok, d in zip(images, valid, draws)])


__all__ = ["JITTER_DRAWS", "OPS", "ColorJitterConfig", "adjust", "apply_color_jitter", "blend", "blend_table", "grey",
           "jitter_image"]
