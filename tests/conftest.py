"""Shared fixtures: the real-data folder and a tiny fake nuScenes dataset written on the fly."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]

FAKE_CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")
FAKE_IMAGE_SIZE = (32, 18)  # width, height


def pytest_configure(config: pytest.Config) -> None:
    """One deliberate thread count for the whole session (cli/threads.py's policy: usable CPUs minus
    busy ones), fixed before torch is imported so that torch, and the CLIs the tests run in-process,
    all use it: on a busy machine `make test` then slows down instead of collapsing."""
    from cli.threads import default_threads

    os.environ.setdefault("OMP_NUM_THREADS", str(default_threads()))


@pytest.fixture(scope="session")
def realdata() -> Path:
    """The real-data folder: env LCPS_REALDATA, default ``<repo>/../shared/realdata``; skips when absent."""
    root = Path(os.environ.get("LCPS_REALDATA", REPO.parent / "shared" / "realdata"))
    if not root.is_dir():
        pytest.skip(f"real data not found at {root} (set LCPS_REALDATA)")
    return root


@pytest.fixture(scope="session")
def nuscenes_realdata(realdata: Path) -> Path:
    """``realdata/nuscenes`` (v1.0-mini, scene-0061 first keyframe); skips when absent."""
    root = realdata / "nuscenes"
    if not (root / "v1.0-mini").is_dir():
        pytest.skip(f"nuScenes real data not found at {root}")
    return root


def _write_json(path: Path, records: list[dict]) -> None:
    path.write_text(json.dumps(records), encoding="utf-8")


def write_fake_nuscenes(
    root: Path,
    scenes: tuple[tuple[str, int], ...] = (("scene-0103", 2), ("scene-0061", 3)),
    version: str = "v1.0-mini",
    labels: bool = True,
    num_points: int = 40,
    seed: int = 0,
) -> Path:
    """Write a minimal nuScenes version folder with real file formats.

    Each sample has a LIDAR_TOP keyframe (``.pcd.bin`` with ``num_points`` points), six camera
    keyframes (tiny JPEGs), one non-keyframe LIDAR_TOP sweep and a RADAR_FRONT keyframe (both must
    be ignored). The sample table is written in reverse time order so that table order differs from
    chain order. Tokens are readable: ``<scene>-s<i>``, ``<scene>-s<i>-<CHANNEL>``.

    Returns:
        root.
    """
    rng = np.random.default_rng(seed)
    vdir = root / version
    vdir.mkdir(parents=True)
    channels = ("LIDAR_TOP", *FAKE_CAMERAS, "RADAR_FRONT")
    sensor = [{"token": f"sensor-{c}", "channel": c, "modality": c.split("_")[0].lower()} for c in channels]
    width, height = FAKE_IMAGE_SIZE
    intrinsic = [[20.0, 0.0, 16.0], [0.0, 20.0, 9.0], [0.0, 0.0, 1.0]]
    calib = [
        {"token": f"calib-{c}", "sensor_token": f"sensor-{c}", "translation": [0.1 * i, 0.0, 1.5],
         "rotation": [np.cos(0.3 * i), 0.0, 0.0, np.sin(0.3 * i)],
         "camera_intrinsic": intrinsic if c.startswith("CAM") else []}
        for i, c in enumerate(channels)
    ]
    jpeg = cv2.imencode(".jpg", rng.integers(0, 255, (height, width, 3), dtype=np.uint8))[1].tobytes()
    scene_rows, sample_rows, sd_rows, ego_rows, seg_rows, pan_rows = [], [], [], [], [], []
    t0 = 1_500_000_000_000_000
    for s_idx, (name, count) in enumerate(scenes):
        tokens = [f"{name}-s{i}" for i in range(count)]
        scene_rows.append({"token": f"{name}-token", "log_token": "log", "nbr_samples": count, "name": name,
                           "description": "fake", "first_sample_token": tokens[0], "last_sample_token": tokens[-1]})
        for i, tok in enumerate(tokens):
            t = t0 + s_idx * 100_000_000 + i * 500_000
            sample_rows.append({"token": tok, "timestamp": t, "scene_token": f"{name}-token",
                                "prev": tokens[i - 1] if i else "", "next": tokens[i + 1] if i + 1 < count else ""})
            for c_idx, c in enumerate(channels):
                sd_token = f"{tok}-{c}"
                ts = t - 5_000 * c_idx
                ext = ".pcd.bin" if c == "LIDAR_TOP" else ".jpg" if c.startswith("CAM") else ".pcd"
                filename = f"samples/{c}/{sd_token}{ext}"
                is_cam = c.startswith("CAM")
                sd_rows.append({"token": sd_token, "sample_token": tok, "ego_pose_token": sd_token,
                                "calibrated_sensor_token": f"calib-{c}", "timestamp": ts, "fileformat": ext[1:],
                                "is_key_frame": True, "height": height if is_cam else 0,
                                "width": width if is_cam else 0, "filename": filename, "prev": "", "next": ""})
                ego_rows.append({"token": sd_token, "timestamp": ts, "rotation": [1.0, 0.0, 0.0, 0.0],
                                 "translation": [10.0 * s_idx + 5.0 * i + 1e-6 * (ts - t), 0.0, 0.0]})
                path = root / filename
                path.parent.mkdir(parents=True, exist_ok=True)
                if c == "LIDAR_TOP":
                    pts = rng.normal(0.0, 10.0, (num_points, 5)).astype("<f4")
                    pts[:, 4] = rng.integers(0, 32, num_points)
                    pts.tofile(path)
                elif is_cam:
                    path.write_bytes(jpeg)
            sweep = f"{tok}-LIDAR_TOP-sweep"
            sd_rows.append({"token": sweep, "sample_token": tok, "ego_pose_token": sweep,
                            "calibrated_sensor_token": "calib-LIDAR_TOP", "timestamp": t + 50_000, "fileformat": "pcd",
                            "is_key_frame": False, "height": 0, "width": 0,
                            "filename": f"sweeps/LIDAR_TOP/{sweep}.pcd.bin", "prev": "", "next": ""})
            ego_rows.append({"token": sweep, "timestamp": t + 50_000, "rotation": [1.0, 0.0, 0.0, 0.0],
                             "translation": [0.0, 0.0, 0.0]})
            if labels:
                lidar = f"{tok}-LIDAR_TOP"
                seg = rng.integers(0, 32, num_points).astype(np.uint8)
                seg_file = f"lidarseg/{version}/{lidar}_lidarseg.bin"
                pan_file = f"panoptic/{version}/{lidar}_panoptic.npz"
                for f in (seg_file, pan_file):
                    (root / f).parent.mkdir(parents=True, exist_ok=True)
                seg.tofile(root / seg_file)
                np.savez_compressed(root / pan_file, data=(seg.astype(np.uint16) * 1000 + rng.integers(0, 5, num_points)).astype(np.uint16))
                seg_rows.append({"token": lidar, "sample_data_token": lidar, "filename": seg_file})
                pan_rows.append({"token": lidar, "sample_data_token": lidar, "filename": pan_file})
    tables = {"sensor": sensor, "calibrated_sensor": calib, "scene": scene_rows, "sample": sample_rows[::-1],
              "sample_data": sd_rows, "ego_pose": ego_rows, "log": [], "map": [], "category": [], "attribute": [],
              "visibility": [], "instance": [], "sample_annotation": []}
    if labels:
        tables["lidarseg"], tables["panoptic"] = seg_rows, pan_rows
    for name, rows in tables.items():
        _write_json(vdir / f"{name}.json", rows)
    return root


@pytest.fixture
def fake_nuscenes(tmp_path: Path) -> Callable[..., Path]:
    """Factory: ``fake_nuscenes(**kwargs)`` writes a fake dataset under tmp_path (see write_fake_nuscenes)."""
    counter = iter(range(1_000_000))

    def make(**kwargs) -> Path:
        return write_fake_nuscenes(tmp_path / f"fake_nuscenes_{next(counter)}", **kwargs)

    return make
