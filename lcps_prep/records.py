"""What a dataset reader hands to the shard writer: one LiDAR keyframe with its cameras."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class CameraRecord:
    """One camera image belonging to a LiDAR keyframe.

    Attributes:
        channel: camera channel name, e.g. "CAM_FRONT" (KITTI: "image_2", "image_3").
        token: camera sample_data token.
        timestamp: t2, microseconds.
        width, height: original image size, pixels.
        intrinsics: (3, 3) float64 K, original pixels.
        ego_from_cam: (4, 4) float64 camera calibrated_sensor.
        global_from_ego: (4, 4) float64 ego pose at t2.
        image_path: the JPEG/PNG file.
        cam_from_lidar_override: (4, 4) float64 when the dataset gives the LiDAR-to-camera transform
            directly (SemanticKITTI), else None (ACPA composes it from the poses).
    """

    channel: str
    token: str
    timestamp: int
    width: int
    height: int
    intrinsics: np.ndarray
    ego_from_cam: np.ndarray
    global_from_ego: np.ndarray
    image_path: Path
    cam_from_lidar_override: np.ndarray | None = None


@dataclass(frozen=True)
class LidarFrame:
    """One LiDAR keyframe, everything needed to write its shard rows.

    Attributes:
        lidar_token: LiDAR sample_data token.
        sample_token: sample token.
        scene_name: e.g. "scene-0061".
        timestamp: t1, microseconds.
        points: (N, 5) float32 ``x, y, z, intensity, ring`` in the LiDAR frame, metres, as in the file.
        ego_from_lidar: (4, 4) float64 LiDAR calibrated_sensor.
        global_from_ego: (4, 4) float64 ego pose at t1.
        cameras: the frame's cameras, in the dataset's channel order.
        lidarseg: (N,) uint8 general classes, or None without labels.
        panoptic: (N,) uint16 ``general*1000+instance``, or None without labels.
        raw_label: (N,) uint32 SemanticKITTI labels, or None.
    """

    lidar_token: str
    sample_token: str
    scene_name: str
    timestamp: int
    points: np.ndarray
    ego_from_lidar: np.ndarray
    global_from_ego: np.ndarray
    cameras: tuple[CameraRecord, ...]
    lidarseg: np.ndarray | None = None
    panoptic: np.ndarray | None = None
    raw_label: np.ndarray | None = None


@dataclass(frozen=True)
class FrameRef:
    """A keyframe to process, cheap to pass to a worker process."""

    lidar_token: str
    scene_name: str
