"""Training-time augmentation that keeps the point-pixel alignment valid (docs/design.md, Frames and the ACPA chain; Training).

Rotation about z and translation move points only; the stored pairs (point row -> pixel) stay
true because they are looked up by row, not re-projected. A flip of the points (x -> -x or
y -> -y) is paired with a horizontal mirror of every image and ``u -> (W - 1) - u`` (W the camera's
original width); two flips are two mirrors, i.e. none. Colour jitter changes pixel values only
(``lcps_model.data.color_jitter``). Evaluation uses no augmentation.

The random numbers of a frame are drawn first (:func:`draw_augment`, a fixed count whatever the
config), then applied (:func:`apply_augment`), so that instance copy-paste
(``lcps_model.data.copy_paste``), which the official order puts before the rigid transform, can take
its own seed from the same draw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import torch

from lcps_model.data.color_jitter import JITTER_DRAWS, ColorJitterConfig, apply_color_jitter
from lcps_model.data.copy_paste import CopyPasteConfig
from lcps_model.data.sample import FrameSample

FLIP_MODES: tuple[str, ...] = ("independent", "official")
"""``AugmentConfig.flips``: x and y each by its own coin, or one of {none, x, y} uniformly (official)."""


@dataclass(frozen=True)
class AugmentConfig:
    """Random augmentation of one training frame.

    Attributes:
        flips: "official" draws one of {none, flip x, flip y} uniformly (the official loader: a
            mirror with probability 2/3, never both); "independent" flips x with ``flip_x_prob`` and
            y with ``flip_y_prob`` (the default of this dataclass, so configs saved before the mode
            existed rebuild the same run; the run presets choose "official", docs/design.md, Training).
        flip_x_prob: probability of x -> -x ("independent" only).
        flip_y_prob: probability of y -> -y ("independent" only).
        rotate_max: rotation about the LiDAR z axis drawn uniformly in [-rotate_max, rotate_max],
            radians (pi: any heading, as the official code).
        translate_xy: translation along x and y each drawn uniformly in [-translate_xy, translate_xy],
            metres (official: +-2 m).
        translate_z: the same along z, metres. Default 0: the grid's z range [-5, 3] m is tight and
            a 2 m lift would push the ground or tall objects into the border cells.
        color_jitter: brightness / contrast / saturation jitter of the images (off by default; the
            SemanticKITTI presets: the official ColorJitter(0.4, 0.4, 0.4) with p 0.5 per image).
        copy_paste: instance copy-paste from the shard folder's instance database (off by default;
            the SemanticKITTI presets: the official contmix rules).
    """

    flips: Literal["independent", "official"] = "independent"
    flip_x_prob: float = 0.5
    flip_y_prob: float = 0.5
    rotate_max: float = math.pi
    translate_xy: float = 2.0
    translate_z: float = 0.0
    color_jitter: ColorJitterConfig = field(default_factory=ColorJitterConfig)
    copy_paste: CopyPasteConfig = field(default_factory=CopyPasteConfig)

    def __post_init__(self) -> None:
        if self.flips not in FLIP_MODES:
            raise ValueError(f"AugmentConfig.flips={self.flips!r}; expected one of {FLIP_MODES}.")
        if self.flips == "official" and (self.flip_x_prob, self.flip_y_prob) != (0.5, 0.5):
            # A probability the official draw would ignore is refused rather than silently unused.
            raise ValueError(f"AugmentConfig.flip_x_prob={self.flip_x_prob} / flip_y_prob={self.flip_y_prob} apply only "
                             f"with flips='independent'; flips='official' draws one of none / x / y uniformly. Set "
                             f"augment.flips=independent to use them.")
        for name in ("flip_x_prob", "flip_y_prob"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"AugmentConfig.{name}={p} is not a probability in [0, 1].")
        for name in ("rotate_max", "translate_xy", "translate_z"):
            if getattr(self, name) < 0:
                raise ValueError(f"AugmentConfig.{name}={getattr(self, name)} must be >= 0.")


@dataclass(frozen=True)
class AugmentDraw:
    """The random choices of one frame's augmentation (what :func:`draw_augment` drew).

    Attributes:
        flip_x, flip_y: mirror x / y (never both under ``flips="official"``).
        angle: rotation about z, radians.
        shift: (3,) float64 translation, metres.
        jitter: (K, JITTER_DRAWS) float64 uniform numbers of the colour jitter, one row per camera slot.
        paste_seed: seed of the copy-paste generator (drawn whether copy-paste is on or not).
    """

    flip_x: bool
    flip_y: bool
    angle: float
    shift: torch.Tensor
    jitter: torch.Tensor
    paste_seed: int


def draw_augment(cfg: AugmentConfig, num_cameras: int, generator: torch.Generator) -> AugmentDraw:
    """Draw one frame's augmentation: always ``6 + JITTER_DRAWS * num_cameras`` uniform numbers and one
    63-bit seed from ``generator``, whatever ``cfg`` says, so a switch or a probability does not shift
    the random stream of later draws.

    Args:
        cfg: augmentation ranges and modes.
        num_cameras: camera slots K of the frame (the manifest's cameras).
        generator: the only source of randomness.
    """
    draw = torch.rand(6, generator=generator, dtype=torch.float64)
    if cfg.flips == "official":
        # One of {none, x, y}, each 1/3: the official loader's np.random.choice(3).
        choice = min(int(draw[0] * 3.0), 2)
        flip_x, flip_y = choice == 1, choice == 2
    else:
        flip_x, flip_y = bool(draw[0] < cfg.flip_x_prob), bool(draw[1] < cfg.flip_y_prob)
    angle = float((2.0 * draw[2] - 1.0) * cfg.rotate_max)
    shift = torch.stack(
        [(2.0 * draw[3] - 1.0) * cfg.translate_xy, (2.0 * draw[4] - 1.0) * cfg.translate_xy, (2.0 * draw[5] - 1.0) * cfg.translate_z]
    )
    jitter = torch.rand(num_cameras, JITTER_DRAWS, generator=generator, dtype=torch.float64)
    paste_seed = int(torch.randint(0, 2**63 - 1, (1,), generator=generator))
    return AugmentDraw(flip_x, flip_y, angle, shift, jitter, paste_seed)


def apply_augment(sample: FrameSample, cfg: AugmentConfig, draw: AugmentDraw) -> FrameSample:
    """Flip, rotate and translate the frame (:func:`transform_frame`), then jitter its images
    (``cfg.color_jitter``; images only, so the order with the mirror does not matter)."""
    out = transform_frame(sample, draw.flip_x, draw.flip_y, draw.angle, draw.shift)
    if out.images is not None and cfg.color_jitter.prob > 0:
        out = out.replace(images=apply_color_jitter(out.images, out.camera_valid, cfg.color_jitter, draw.jitter))
    return out


def augment_frame(sample: FrameSample, cfg: AugmentConfig, generator: torch.Generator) -> FrameSample:
    """Flip, rotate, translate and colour-jitter one frame; returns a new sample (the input is not
    modified). Copy-paste is not applied here (it needs the instance database:
    ``ShardDataset.__getitem__`` runs it between :func:`draw_augment` and :func:`apply_augment`).

    The draws are those of :func:`draw_augment` (a fixed count per frame; the first six are the
    flips, the angle and the shift).

    Args:
        sample: the frame; ``xyz`` (N, 3) float32 metres, ``pair_uv`` (P, 2) original pixels,
            ``images`` (K, 3, h, w) uint8 or None.
        cfg: augmentation ranges.
        generator: the only source of randomness.

    Returns:
        The augmented frame: xyz transformed, and if exactly one flip was applied the images mirrored
        horizontally and u replaced by (W_k - 1) - u of the pair's camera k.
    """
    return apply_augment(sample, cfg, draw_augment(cfg, int(sample.camera_valid.shape[0]), generator))


def transform_frame(sample: FrameSample, flip_x: bool, flip_y: bool, angle: float, shift: torch.Tensor) -> FrameSample:
    """Apply a given flip / rotation / translation (deterministic part of ``augment_frame``).

    Points: p' = R_z(angle) @ F @ p + shift, with F = diag(-1 if flip_x, -1 if flip_y, 1).

    Args:
        sample: the frame.
        flip_x, flip_y: mirror the x / y coordinate.
        angle: rotation about z, radians, counter-clockwise seen from above.
        shift: (3,) translation, metres.
    """
    c, s = math.cos(angle), math.sin(angle)
    lidar_from_input = torch.tensor(
        [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64
    ) @ torch.diag(torch.tensor([-1.0 if flip_x else 1.0, -1.0 if flip_y else 1.0, 1.0], dtype=torch.float64))
    xyz = (sample.xyz.double() @ lidar_from_input.T + shift.double()).float()
    changes: dict = {"xyz": xyz}
    if flip_x != flip_y:
        width = sample.camera_size[:, 0].to(sample.pair_uv.dtype)  # (K,) original widths
        uv = sample.pair_uv.clone()
        uv[:, 0] = width[sample.pair_camera] - 1.0 - uv[:, 0]
        changes["pair_uv"] = uv
        if sample.images is not None:
            changes["images"] = sample.images.flip(-1)
    return sample.replace(**changes)
