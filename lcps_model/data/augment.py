"""Training-time augmentation that keeps the point-pixel alignment valid (docs/design.md, Frames and the ACPA chain; Training).

Rotation about z and translation move points only; the stored pairs (point row -> pixel) stay
true because they are looked up by row, not re-projected. A flip of the points (x -> -x or
y -> -y) is paired with a horizontal mirror of every image and ``u -> (W - 1) - u`` (W the camera's
original width); two flips are two mirrors, i.e. none. Evaluation uses no augmentation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from lcps_model.data.sample import FrameSample


@dataclass(frozen=True)
class AugmentConfig:
    """Random augmentation of one training frame.

    Attributes:
        flip_x_prob: probability of x -> -x.
        flip_y_prob: probability of y -> -y.
        rotate_max: rotation about the LiDAR z axis drawn uniformly in [-rotate_max, rotate_max],
            radians (pi: any heading, as the official code).
        translate_xy: translation along x and y each drawn uniformly in [-translate_xy, translate_xy],
            metres (official: +-2 m).
        translate_z: the same along z, metres. Default 0: the grid's z range [-5, 3] m is tight and
            a 2 m lift would push the ground or tall objects into the border cells.
    """

    flip_x_prob: float = 0.5
    flip_y_prob: float = 0.5
    rotate_max: float = math.pi
    translate_xy: float = 2.0
    translate_z: float = 0.0

    def __post_init__(self) -> None:
        for name in ("flip_x_prob", "flip_y_prob"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"AugmentConfig.{name}={p} is not a probability in [0, 1].")
        for name in ("rotate_max", "translate_xy", "translate_z"):
            if getattr(self, name) < 0:
                raise ValueError(f"AugmentConfig.{name}={getattr(self, name)} must be >= 0.")


def augment_frame(sample: FrameSample, cfg: AugmentConfig, generator: torch.Generator) -> FrameSample:
    """Flip, rotate and translate one frame; returns a new sample (the input is not modified).

    Exactly six numbers are drawn from ``generator`` per call whatever ``cfg`` says, so changing a
    probability to 0 does not shift the random stream of later draws.

    Args:
        sample: the frame; ``xyz`` (N, 3) float32 metres, ``pair_uv`` (P, 2) original pixels,
            ``images`` (K, 3, h, w) uint8 or None.
        cfg: augmentation ranges.
        generator: the only source of randomness.

    Returns:
        The augmented frame: xyz transformed, and if exactly one flip was applied the images mirrored
        horizontally and u replaced by (W_k - 1) - u of the pair's camera k.
    """
    draw = torch.rand(6, generator=generator, dtype=torch.float64)
    flip_x = bool(draw[0] < cfg.flip_x_prob)
    flip_y = bool(draw[1] < cfg.flip_y_prob)
    angle = float((2.0 * draw[2] - 1.0) * cfg.rotate_max)
    shift = torch.stack(
        [(2.0 * draw[3] - 1.0) * cfg.translate_xy, (2.0 * draw[4] - 1.0) * cfg.translate_xy, (2.0 * draw[5] - 1.0) * cfg.translate_z]
    )
    return transform_frame(sample, flip_x, flip_y, angle, shift)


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
