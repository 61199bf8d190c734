"""The reader and ACPA on the real nuScenes v1.0-mini keyframe (scene-0061), figures of docs/design.md, Frames and the ACPA chain."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lcps_prep.acpa import align_camera, compose_cam_from_lidar
from lcps_prep.geometry import apply_transform, project_pinhole
from lcps_prep.nuscenes import CAMERAS, NuScenesReader, decode_image

LIDAR_TOKEN = "9d9bf11fb0e144c8b446d54a8a00184f"
SAMPLE_TOKEN = "ca9a282c9e77460f8360f564131a8af5"
# docs/design.md, Frames and the ACPA chain: camera timestamp minus LiDAR timestamp (ms) and median compensated-vs-plain pixel shift.
CAMERA_DT_MS = {"CAM_FRONT": -35.5, "CAM_FRONT_RIGHT": -27.6, "CAM_FRONT_LEFT": -43.1,
                "CAM_BACK": -10.4, "CAM_BACK_LEFT": -0.5, "CAM_BACK_RIGHT": -20.1}
MEDIAN_SHIFT_PX = {"CAM_FRONT": 13.6, "CAM_FRONT_LEFT": 38.5, "CAM_BACK_LEFT": 0.75}


@pytest.fixture(scope="module")
def frame(nuscenes_realdata: Path):
    reader = NuScenesReader(nuscenes_realdata, "v1.0-mini")
    refs = reader.keyframes(reader.select_scenes(scenes=["scene-0061"]))
    assert [r.lidar_token for r in refs] == [LIDAR_TOKEN]
    return reader.load_frame(LIDAR_TOKEN)


def test_reader_loads_the_keyframe(nuscenes_realdata: Path, frame):
    reader = NuScenesReader(nuscenes_realdata, "v1.0-mini")
    assert not reader.has_labels and not reader.has_lidarseg and not reader.has_panoptic
    assert reader.select_scenes("mini_train", allow_partial=True) == ["scene-0061"]
    assert frame.points.shape == (34_688, 5) and frame.points.dtype == np.float32
    assert np.all(np.isfinite(frame.points))
    assert frame.lidarseg is None and frame.panoptic is None
    assert frame.sample_token == SAMPLE_TOKEN and frame.scene_name == "scene-0061"
    assert frame.ego_from_lidar.dtype == np.float64 and frame.global_from_ego.shape == (4, 4)
    assert tuple(c.channel for c in frame.cameras) == CAMERAS
    for cam in frame.cameras:
        assert (cam.width, cam.height) == (1600, 900) and cam.image_path.is_file()
        assert (cam.timestamp - frame.timestamp) / 1000.0 == pytest.approx(CAMERA_DT_MS[cam.channel], abs=0.06)
        assert cam.intrinsics.shape == (3, 3) and cam.cam_from_lidar_override is None


def test_decode_real_image(frame):
    cam = frame.cameras[0]
    image = decode_image(cam.image_path, cam.width, cam.height)
    assert image.shape == (900, 1600, 3) and image.dtype == np.uint8


def _shifts(frame, cam):
    comp = compose_cam_from_lidar(frame.ego_from_lidar, frame.global_from_ego, cam.global_from_ego, cam.ego_from_cam)
    plain = compose_cam_from_lidar(frame.ego_from_lidar, frame.global_from_ego, cam.global_from_ego, cam.ego_from_cam,
                                   compensate=False)
    pairs = align_camera(frame.points[:, :3], comp, cam.intrinsics, cam.width, cam.height)
    uv_plain, _ = project_pinhole(apply_transform(plain, frame.points[pairs.point_index, :3]), cam.intrinsics)
    return pairs, np.linalg.norm(pairs.uv - uv_plain, axis=1)


def test_points_per_camera(frame):
    for cam in frame.cameras:
        pairs, _ = _shifts(frame, cam)
        # docs/design.md, Frames and the ACPA chain: about 3,000-4,800; CAM_BACK has 4,822 with the no-margin bounds (devkit, 1-px margin: 4,820).
        assert 3_000 <= len(pairs.point_index) <= 4_900, (cam.channel, len(pairs.point_index))


@pytest.mark.parametrize("channel", sorted(MEDIAN_SHIFT_PX))
def test_compensation_median_pixel_shift(frame, channel):
    cam = next(c for c in frame.cameras if c.channel == channel)
    _, shift = _shifts(frame, cam)
    assert float(np.median(shift)) == pytest.approx(MEDIAN_SHIFT_PX[channel], rel=0.1)
