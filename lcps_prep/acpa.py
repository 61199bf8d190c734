"""ACPA: asynchronous compensation pixel alignment (docs/design.md, Frames and the ACPA chain)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lcps_prep.geometry import invert_transform


def compose_cam_from_lidar(
    ego_from_lidar: np.ndarray,
    global_from_ego_t1: np.ndarray,
    global_from_ego_t2: np.ndarray,
    ego_from_cam: np.ndarray,
    compensate: bool = True,
) -> np.ndarray:
    """The transform from the LiDAR frame at t1 into camera k at its own timestamp t2.

    Args:
        ego_from_lidar: (4, 4) float64 LiDAR calibrated_sensor.
        global_from_ego_t1: (4, 4) float64 ego pose at the LiDAR timestamp t1.
        global_from_ego_t2: (4, 4) float64 ego pose at the camera timestamp t2.
        ego_from_cam: (4, 4) float64 camera calibrated_sensor.
        compensate: False gives the ablation (ego assumed static between t1 and t2).

    Returns:
        (4, 4) float64 ``cam_from_lidar``.
    """
    cam_from_ego = invert_transform(ego_from_cam)
    if not compensate:
        return cam_from_ego @ ego_from_lidar
    ego_t2_from_global = invert_transform(global_from_ego_t2)
    return (
        cam_from_ego            # inverse of the camera's calibrated_sensor
        @ ego_t2_from_global    # inverse of the ego pose at the camera timestamp
        @ global_from_ego_t1    # ego pose at the LiDAR timestamp
        @ ego_from_lidar        # the LiDAR's calibrated_sensor
    )


@dataclass(frozen=True)
class CameraPairs:
    """The point-pixel pairs of one camera.

    Attributes:
        point_index: (P,) int32 rows of the input points, ascending.
        uv: (P, 2) float64 original-image pixels (u right, v down, pixel centres at integers).
        depth: (P,) float64 camera-frame z, metres, > min_depth.
    """

    point_index: np.ndarray
    uv: np.ndarray
    depth: np.ndarray


def align_camera(
    points_lidar: np.ndarray,
    cam_from_lidar: np.ndarray,
    intrinsics: np.ndarray,
    width: int,
    height: int,
    min_depth: float = 1.0,
) -> CameraPairs:
    """Project every point into one camera and keep those that land in the image.

    A pair is kept when depth > min_depth (strict) and 0 <= u <= width-1 and 0 <= v <= height-1.
    No border margin is applied (that is a display choice, not geometry).

    Args:
        points_lidar: (N, 3) LiDAR frame at t1, metres (float32 or float64; computed in float64).
        cam_from_lidar: (4, 4) float64 from compose_cam_from_lidar.
        intrinsics: (3, 3) float64 K in original-image pixels.
        width, height: original image size, pixels.
        min_depth: metres.

    Returns:
        CameraPairs, point indices ascending.
    """
    return align_cameras(points_lidar, [cam_from_lidar], [intrinsics], [(width, height)], min_depth)[0]


def align_cameras(
    points_lidar: np.ndarray,
    cam_from_lidar: "list[np.ndarray]",
    intrinsics: "list[np.ndarray]",
    sizes: "list[tuple[int, int]]",
    min_depth: float = 1.0,
) -> list[CameraPairs]:
    """align_camera for several cameras at once (one matrix product for all of them).

    Args:
        points_lidar: (N, 3) LiDAR frame at t1, metres (computed in float64).
        cam_from_lidar: K (4, 4) float64 transforms, one per camera.
        intrinsics: K (3, 3) float64 pinhole matrices, original-image pixels.
        sizes: K (width, height) original image sizes, pixels.
        min_depth: metres; a pair needs depth > min_depth.

    Returns:
        K CameraPairs in camera order, point indices ascending within each.
    """
    x, y, z = np.asarray(points_lidar, dtype=np.float64).T.copy()  # contiguous (N,) rows
    # Written out as broadcast multiply-adds rather than (K, 4) @ (4, N) BLAS products: a
    # multithreaded BLAS spins badly for these thin products on a busy machine (5x slower), while
    # these loops run at memory speed in every prep worker process.
    m_all = np.stack([np.asarray(m, dtype=np.float64) for m in cam_from_lidar])  # (K, 4, 4)
    depth_rows = m_all[:, 2]  # (K, 4): camera-frame z of every point in every camera first,
    depth = depth_rows[:, 3:4] + depth_rows[:, 0:1] * x + depth_rows[:, 1:2] * y + depth_rows[:, 2:3] * z  # (K, N)
    out = []
    for c, (width, height) in enumerate(sizes):
        # ... then the pinhole rows uvw = (K @ M[:3]) @ p only for the points in front of camera c.
        idx = np.flatnonzero(depth[c] > min_depth)
        a = np.asarray(intrinsics[c], dtype=np.float64) @ m_all[c, :3]  # (3, 4)
        px, py, pz = x[idx], y[idx], z[idx]
        uvw = a[:, 3:4] + a[:, 0:1] * px + a[:, 1:2] * py + a[:, 2:3] * pz  # (3, n_front)
        u = uvw[0] / uvw[2]
        v = uvw[1] / uvw[2]
        inside = (u >= 0) & (u <= width - 1) & (v >= 0) & (v <= height - 1)
        keep = idx[inside]
        uv = np.stack([u[inside], v[inside]], axis=1)
        out.append(CameraPairs(point_index=keep.astype(np.int32), uv=uv, depth=depth[c, keep]))
    return out


def stored_pixel_index(uv: np.ndarray, width: int, height: int, stored_width: int, stored_height: int) -> tuple[np.ndarray, np.ndarray]:
    """Integer (row, col) in the stored, scaled image for original-image pixel coordinates.

    Uses the align_corners convention: original pixel centre 0 maps to stored 0 and W-1 to w_s-1,
    so the result is always inside the stored image.

    Args:
        uv: (P, 2) float original pixels with 0 <= u <= W-1, 0 <= v <= H-1.
        width, height: original size W, H.
        stored_width, stored_height: stored size w_s, h_s.

    Returns:
        row, col: (P,) int32.
    """
    sx = (stored_width - 1) / max(width - 1, 1)
    sy = (stored_height - 1) / max(height - 1, 1)
    col = np.clip(np.rint(uv[:, 0] * sx), 0, stored_width - 1).astype(np.int32)
    row = np.clip(np.rint(uv[:, 1] * sy), 0, stored_height - 1).astype(np.int32)
    return row, col
