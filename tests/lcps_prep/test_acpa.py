"""ACPA: contracts, the stored-image index, and agreement with the nuScenes devkit's projection chain."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from pyquaternion import Quaternion

from lcps_prep.acpa import align_camera, compose_cam_from_lidar, stored_pixel_index
from lcps_prep.geometry import invert_transform, transform_matrix

K = np.array([[1000.0, 0.0, 800.0], [0.0, 1000.0, 450.0], [0.0, 0.0, 1.0]])
W, H = 1600, 900


def test_compose_matches_names():
    rng = np.random.default_rng(0)
    ego_from_lidar, g1, g2, ego_from_cam = (transform_matrix(rng.normal(0, 5, 3), rng.normal(size=4)) for _ in range(4))
    comp = compose_cam_from_lidar(ego_from_lidar, g1, g2, ego_from_cam)
    np.testing.assert_allclose(comp, invert_transform(ego_from_cam) @ invert_transform(g2) @ g1 @ ego_from_lidar, atol=1e-12)
    plain = compose_cam_from_lidar(ego_from_lidar, g1, g2, ego_from_cam, compensate=False)
    np.testing.assert_allclose(plain, invert_transform(ego_from_cam) @ ego_from_lidar, atol=1e-12)
    # A static ego (same pose at t1 and t2) makes compensation a no-op.
    np.testing.assert_allclose(compose_cam_from_lidar(ego_from_lidar, g1, g1, ego_from_cam), plain, atol=1e-12)


def test_align_camera_contract():
    rng = np.random.default_rng(2)
    pts = rng.uniform(-40, 40, (5000, 3)).astype(np.float32)
    pairs = align_camera(pts, np.eye(4), K, W, H, min_depth=1.0)
    assert pairs.point_index.dtype == np.int32 and pairs.uv.dtype == np.float64 and pairs.depth.dtype == np.float64
    assert pairs.uv.shape == (len(pairs.point_index), 2) and pairs.depth.shape == (len(pairs.point_index),)
    assert 0 < len(pairs.point_index) < len(pts)
    assert np.all(np.diff(pairs.point_index) > 0)
    assert np.all(pairs.depth > 1.0) and np.all(np.isfinite(pairs.uv))
    assert np.all((pairs.uv >= 0) & (pairs.uv <= [W - 1, H - 1]))
    np.testing.assert_allclose(pairs.depth, pts[pairs.point_index, 2].astype(np.float64))


def test_empty_input_gives_empty_pairs():
    pairs = align_camera(np.zeros((0, 3)), np.eye(4), K, W, H)
    assert pairs.point_index.shape == (0,) and pairs.uv.shape == (0, 2) and pairs.depth.shape == (0,)


def test_stored_pixel_index_corners_and_centre():
    uv = np.array([[0.0, 0.0], [W - 1, H - 1], [(W - 1) / 2, (H - 1) / 2], [W - 1, 0.0]])
    row, col = stored_pixel_index(uv, W, H, 640, 360)
    np.testing.assert_array_equal(col, [0, 639, 320, 639])  # 799.5 * 639 / 1599 = 319.5 -> rint 320
    np.testing.assert_array_equal(row, [0, 359, 180, 0])    # 449.5 * 359 / 899 = 179.5 -> rint 180
    assert row.dtype == np.int32 and col.dtype == np.int32


def _devkit_chain(points: np.ndarray, tables: dict, lidar_sd: dict, cam_sd: dict) -> tuple[np.ndarray, np.ndarray]:
    """nuScenes devkit ``map_pointcloud_to_image`` step by step, in float64, without its mask.

    Returns (N, 2) uv and (N,) depth for every point.
    """
    pc = points[:, :3].T.astype(np.float64)  # (3, N), the devkit's layout
    cs = tables["calibrated_sensor"][lidar_sd["calibrated_sensor_token"]]
    pc = Quaternion(cs["rotation"]).rotation_matrix @ pc
    pc = pc + np.array(cs["translation"])[:, None]
    pose = tables["ego_pose"][lidar_sd["ego_pose_token"]]
    pc = Quaternion(pose["rotation"]).rotation_matrix @ pc
    pc = pc + np.array(pose["translation"])[:, None]
    pose = tables["ego_pose"][cam_sd["ego_pose_token"]]
    pc = pc - np.array(pose["translation"])[:, None]
    pc = Quaternion(pose["rotation"]).rotation_matrix.T @ pc
    cs = tables["calibrated_sensor"][cam_sd["calibrated_sensor_token"]]
    pc = pc - np.array(cs["translation"])[:, None]
    pc = Quaternion(cs["rotation"]).rotation_matrix.T @ pc
    depth = pc[2].copy()
    viewpad = np.eye(4)
    viewpad[:3, :3] = np.array(cs["camera_intrinsic"])
    proj = (viewpad @ np.vstack([pc, np.ones((1, pc.shape[1]))]))[:3]
    proj = proj / proj[2:3]  # view_points(normalize=True)
    return proj[:2].T, depth


def _load_tables(version_dir: Path) -> dict:
    return {
        name: {r["token"]: r for r in json.loads((version_dir / f"{name}.json").read_text())}
        for name in ("calibrated_sensor", "ego_pose", "sample_data", "sensor")
    }


def test_agrees_with_devkit_chain_on_real_keyframe(nuscenes_realdata: Path):
    tables = _load_tables(nuscenes_realdata / "v1.0-mini")
    channel_of = {t: tables["sensor"][c["sensor_token"]]["channel"] for t, c in tables["calibrated_sensor"].items()}
    by_channel = {channel_of[sd["calibrated_sensor_token"]]: sd for sd in tables["sample_data"].values() if sd["is_key_frame"]}
    lidar_sd = by_channel["LIDAR_TOP"]
    points = np.fromfile(nuscenes_realdata / lidar_sd["filename"], dtype=np.float32).reshape(-1, 5)

    def pose(rec: dict) -> np.ndarray:
        return transform_matrix(rec["translation"], rec["rotation"])

    ego_from_lidar = pose(tables["calibrated_sensor"][lidar_sd["calibrated_sensor_token"]])
    global_from_ego_t1 = pose(tables["ego_pose"][lidar_sd["ego_pose_token"]])
    for channel in ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT"):
        cam_sd = by_channel[channel]
        w, h = cam_sd["width"], cam_sd["height"]
        cam_cs = tables["calibrated_sensor"][cam_sd["calibrated_sensor_token"]]
        cam_from_lidar = compose_cam_from_lidar(
            ego_from_lidar, global_from_ego_t1, pose(tables["ego_pose"][cam_sd["ego_pose_token"]]), pose(cam_cs)
        )
        pairs = align_camera(points[:, :3], cam_from_lidar, np.array(cam_cs["camera_intrinsic"]), w, h)
        ref_uv, ref_depth = _devkit_chain(points, tables, lidar_sd, cam_sd)
        devkit_mask = (ref_depth > 1.0) & (ref_uv[:, 0] > 1) & (ref_uv[:, 0] < w - 1) & (ref_uv[:, 1] > 1) & (ref_uv[:, 1] < h - 1)
        devkit_kept = np.flatnonzero(devkit_mask)
        assert len(devkit_kept) > 2500, channel
        # Every point the devkit keeps is kept here, at the same pixel and depth.
        pos = np.searchsorted(pairs.point_index, devkit_kept)
        assert np.all(pairs.point_index[np.minimum(pos, len(pairs.point_index) - 1)] == devkit_kept), channel
        np.testing.assert_allclose(pairs.uv[pos], ref_uv[devkit_kept], atol=1e-3, rtol=0, err_msg=channel)
        np.testing.assert_allclose(pairs.depth[pos], ref_depth[devkit_kept], atol=1e-6, rtol=0, err_msg=channel)
        # The only extra points are those in the devkit's 1-pixel border margin (docs/design.md, Frames and the ACPA chain bounds).
        ours_mask = (ref_depth > 1.0) & (ref_uv[:, 0] >= 0) & (ref_uv[:, 0] <= w - 1) & (ref_uv[:, 1] >= 0) & (ref_uv[:, 1] <= h - 1)
        np.testing.assert_array_equal(pairs.point_index, np.flatnonzero(ours_mask), err_msg=channel)
