"""Collate frames into one ragged batch: concatenated points plus offsets, in a typed structure."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import torch

from lcps_model.nn.inputs import CameraPointBatch, PointBatch
from lcps_model.data.sample import FrameSample


@dataclass(frozen=True)
class Batch:
    """B frames concatenated along the point axis.

    Attributes:
        points: the network input: xyz (N, 3) float32 metres, intensity (N,), batch_index (N,) int64.
        offsets: (B + 1,) int64; frame b owns point rows ``offsets[b]:offsets[b + 1]``.
        tokens: the B LiDAR tokens.
        sem_labels: (N,) int64 class per point (0 = ignore), or None for unlabelled frames.
        inst_labels: (N,) int64 instance id per point, unique within its frame (0 = none), or None.
        pair_point: (P,) int64 row in the batch's points of each point-camera pair.
        pair_camera: (P,) int64 camera slot of each pair; the pair's frame is
            ``points.batch_index[pair_point]``.
        pair_uv: (P, 2) float32 (u, v) in original-image pixels.
        camera_size: (B, K, 2) int64 original (width, height) of every camera slot.
        camera_valid: (B, K) bool.
        images: (B, K, 3, h, w) uint8 RGB stored images, or None when not loaded.
        eval_inst_labels: (N,) int64 benchmark instance keys (``FrameSample.eval_inst``) when every
            frame has them, else None.
    """

    points: PointBatch
    offsets: torch.Tensor
    tokens: list[str]
    sem_labels: torch.Tensor | None
    inst_labels: torch.Tensor | None
    pair_point: torch.Tensor
    pair_camera: torch.Tensor
    pair_uv: torch.Tensor
    camera_size: torch.Tensor
    camera_valid: torch.Tensor
    images: torch.Tensor | None
    eval_inst_labels: torch.Tensor | None = None

    @property
    def batch_size(self) -> int:
        return len(self.tokens)

    def to(self, device: torch.device | str, non_blocking: bool = False) -> "Batch":
        """A copy with every tensor on ``device``."""

        def move(value):
            return value.to(device, non_blocking=non_blocking) if isinstance(value, torch.Tensor) else value

        points = PointBatch(
            **{f.name: move(getattr(self.points, f.name)) for f in dataclasses.fields(self.points)}
        )
        fields = {f.name: move(getattr(self, f.name)) for f in dataclasses.fields(self) if f.name != "points"}
        return Batch(points=points, **fields)

    def pin_memory(self) -> "Batch":
        """Called by DataLoader(pin_memory=True)."""
        def pin(value):
            return value.pin_memory() if isinstance(value, torch.Tensor) else value

        points = PointBatch(**{f.name: pin(getattr(self.points, f.name)) for f in dataclasses.fields(self.points)})
        return Batch(points=points, **{f.name: pin(getattr(self, f.name)) for f in dataclasses.fields(self) if f.name != "points"})


def network_input(batch: Batch, uses_images: bool) -> PointBatch:
    """What ``LCPSNet.forward`` takes: the points, plus images and pairs for a fused model.

    Args:
        batch: collated frames.
        uses_images: the network has an image branch (``ModelConfig.uses_images``).

    Returns:
        ``batch.points`` for a LiDAR-only network, else a ``CameraPointBatch`` over the same tensors.

    Raises:
        ValueError: a fused network but the batch was loaded without images.
    """
    if not uses_images:
        return batch.points
    if batch.images is None:
        raise ValueError(f"frames {batch.tokens}: the model fuses camera images but the batch has none; open the "
                         f"shards with ShardDataset(..., load_images=True).")
    p = batch.points
    return CameraPointBatch(xyz=p.xyz, intensity=p.intensity, batch_index=p.batch_index, batch_size=p.batch_size,
                            images=batch.images, camera_valid=batch.camera_valid, camera_size=batch.camera_size,
                            pair_point=batch.pair_point, pair_camera=batch.pair_camera, pair_uv=batch.pair_uv)


def collate_frames(samples: Sequence[FrameSample]) -> Batch:
    """Concatenate frames into a Batch (the DataLoader ``collate_fn``).

    Args:
        samples: B >= 1 frames; either all labelled or all unlabelled; images all loaded (of one
            stored size) or none.

    Returns:
        The batch; pair rows are shifted by each frame's point offset.

    Raises:
        ValueError: mixed labelled / unlabelled frames, or images of different sizes.
    """
    if not samples:
        raise ValueError("collate_frames needs at least one frame.")
    counts = torch.tensor([s.num_points for s in samples], dtype=torch.int64)
    offsets = torch.zeros(len(samples) + 1, dtype=torch.int64)
    offsets[1:] = torch.cumsum(counts, 0)
    batch_index = torch.repeat_interleave(torch.arange(len(samples)), counts)
    labelled = [s.sem is not None for s in samples]
    if any(labelled) and not all(labelled):
        unlabelled = [s.token for s, ok in zip(samples, labelled) if not ok]
        raise ValueError(f"batch mixes labelled and unlabelled frames (no labels: {unlabelled}).")
    has_images = [s.images is not None for s in samples]
    if any(has_images) and not all(has_images):
        raise ValueError("batch mixes frames with and without images; use one load_images setting.")
    images = None
    if all(has_images):
        shapes = {tuple(s.images.shape) for s in samples}
        if len(shapes) > 1:
            raise ValueError(f"frames of one batch have stored images of different shapes {sorted(shapes)}.")
        images = torch.stack([s.images for s in samples])
    pair_shift = torch.repeat_interleave(offsets[:-1], torch.tensor([len(s.pair_point) for s in samples]))
    return Batch(
        points=PointBatch(
            xyz=torch.cat([s.xyz for s in samples]),
            intensity=torch.cat([s.intensity for s in samples]),
            batch_index=batch_index,
            batch_size=len(samples),
        ),
        offsets=offsets,
        tokens=[s.token for s in samples],
        sem_labels=torch.cat([s.sem for s in samples]) if all(labelled) else None,
        inst_labels=torch.cat([s.inst for s in samples]) if all(labelled) else None,
        pair_point=torch.cat([s.pair_point for s in samples]) + pair_shift,
        pair_camera=torch.cat([s.pair_camera for s in samples]),
        pair_uv=torch.cat([s.pair_uv for s in samples]),
        camera_size=torch.stack([s.camera_size for s in samples]),
        camera_valid=torch.stack([s.camera_valid for s in samples]),
        images=images,
        eval_inst_labels=(torch.cat([s.eval_inst for s in samples])
                          if all(s.eval_inst is not None for s in samples) else None),
    )
