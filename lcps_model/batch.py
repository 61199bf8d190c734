"""Typed network input: a ragged batch of LiDAR frames as concatenated points plus a frame index."""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import Tensor


@dataclass(frozen=True)
class PointBatch:
    """Points of ``batch_size`` frames, concatenated.

    Attributes:
        xyz: (N, 3) float32 points, each in its own frame's LiDAR frame, metres.
        intensity: (N,) float32 intensity / remission, as stored in the shards.
        batch_index: (N,) int64 frame of each point, in ``[0, batch_size)``.
        batch_size: B, number of frames (a frame may have no points).

    Raises:
        ValueError: on wrong shapes, dtypes, devices or frame indices.
    """

    xyz: Tensor
    intensity: Tensor
    batch_index: Tensor
    batch_size: int

    def __post_init__(self) -> None:
        if self.xyz.ndim != 2 or self.xyz.shape[1] != 3 or self.xyz.dtype != torch.float32:
            raise ValueError(f"PointBatch.xyz must be (N, 3) float32; got {tuple(self.xyz.shape)} {self.xyz.dtype}")
        n = self.xyz.shape[0]
        if self.intensity.shape != (n,) or self.intensity.dtype != torch.float32:
            raise ValueError(f"PointBatch.intensity must be ({n},) float32; got "
                             f"{tuple(self.intensity.shape)} {self.intensity.dtype}")
        if self.batch_index.shape != (n,) or self.batch_index.dtype != torch.int64:
            raise ValueError(f"PointBatch.batch_index must be ({n},) int64; got "
                             f"{tuple(self.batch_index.shape)} {self.batch_index.dtype}")
        if not isinstance(self.batch_size, int) or self.batch_size < 1:
            raise ValueError(f"PointBatch.batch_size must be an int >= 1; got {self.batch_size!r}")
        devices = {self.xyz.device, self.intensity.device, self.batch_index.device}
        if len(devices) != 1:
            raise ValueError(f"PointBatch tensors must share one device; got {sorted(map(str, devices))}")
        if n and (int(self.batch_index.min()) < 0 or int(self.batch_index.max()) >= self.batch_size):
            raise ValueError(f"PointBatch.batch_index must lie in [0, {self.batch_size}); got "
                             f"[{int(self.batch_index.min())}, {int(self.batch_index.max())}]")

    @property
    def num_points(self) -> int:
        """N, points over all frames."""
        return int(self.xyz.shape[0])

    @property
    def device(self) -> torch.device:
        """Device of the point tensors."""
        return self.xyz.device

    def to(self, device: torch.device | str) -> "PointBatch":
        """A copy with the point tensors on ``device``; subclasses must move their own tensor fields."""
        return replace(self, xyz=self.xyz.to(device), intensity=self.intensity.to(device),
                       batch_index=self.batch_index.to(device))
