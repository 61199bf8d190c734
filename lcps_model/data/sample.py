"""One frame as the model stage sees it: points, training labels, point-pixel pairs, images."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class FrameSample:
    """One LiDAR keyframe read from a shard folder (CPU tensors).

    Attributes:
        token: LiDAR keyframe token.
        xyz: (N, 3) float32, LiDAR frame, metres (after augmentation when augmented).
        intensity: (N,) float32 as stored.
        sem: (N,) int64 challenge / train class (0 = ignore), or None for unlabelled frames.
        inst: (N,) int64 instance id unique in the frame (0 for stuff / ignore), or None.
        pair_point: (P,) int64 row in ``xyz`` of each point-camera pair.
        pair_camera: (P,) int64 camera slot (index into the manifest's ``cameras``).
        pair_uv: (P, 2) float32 (u, v) in original-image pixels of that camera.
        camera_size: (K, 2) int64 original (width, height) per camera slot; 0 for a missing camera.
        camera_valid: (K,) bool, the frame has this camera.
        images: (K, 3, h, w) uint8 RGB stored images (zeros for a missing camera), or None when
            images were not loaded.
        eval_inst: (N,) int64 instance key of the benchmark's own evaluator where it differs from
            ``inst`` (SemanticKITTI: the whole uint32 raw label, for every point), else None.
    """

    token: str
    xyz: torch.Tensor
    intensity: torch.Tensor
    sem: torch.Tensor | None
    inst: torch.Tensor | None
    pair_point: torch.Tensor
    pair_camera: torch.Tensor
    pair_uv: torch.Tensor
    camera_size: torch.Tensor
    camera_valid: torch.Tensor
    images: torch.Tensor | None
    eval_inst: torch.Tensor | None = None

    @property
    def num_points(self) -> int:
        return int(self.xyz.shape[0])

    def replace(self, **changes) -> "FrameSample":
        """A copy with some fields replaced (the sample itself is never modified)."""
        return dataclasses.replace(self, **changes)
