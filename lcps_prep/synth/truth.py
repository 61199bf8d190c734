"""Exact point-to-pixel ground truth, independent of the written JSON tables.

For each keyframe LiDAR point (a world surface point at the LiDAR time t1) and each camera (its
own time t2) the truth is where that surface point appears in the rendered image: static points
stay put; points on a moving object move rigidly with it from its pose at t1 to its pose at t2.
The point is visible when the ray from the camera centre to it hits nothing nearer (an exact
occlusion test with the same ray caster, no pixel rounding).

On disk (``<out_root>/synth_truth/``):
    ``<lidar_token>.npz``: ``points_global`` (N, 3) float64 hit points at t1; ``object_id`` (N,)
    int32 (0 ground, k + 1 primitive k, as in the object-id images); ``moving`` (N,) bool;
    ``general`` (N,) uint8; ``channels`` (6,) str; per object k (object id k + 1):
    ``object_centre`` (M, 3) float64 global centre at t1, ``object_yaw`` (M,), ``object_general``
    (M,) uint8, ``object_instance`` (M,) int32 (panoptic id, 0 stuff), ``object_moving`` (M,) bool;
    ``lidar_origin`` (3,) float64 global LiDAR position at t1; per channel CH: ``uv_CH`` (N, 2) float64 true
    pixel (nan where behind the camera), ``depth_CH`` (N,) float64 camera-frame z at t2,
    ``visible_CH`` (N,) bool (in front, inside 0..W-1 x 0..H-1, not occluded), ``cam_token_CH``.
    ``<cam_token>_render.npz`` (when written): ``object_id`` (H, W) int32 (-1 sky), ``general``
    (H, W) uint8 (255 sky), ``depth`` (H, W) float32 (0 sky) of that keyframe image.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lcps_prep.synth.camera import GROUND_ID
from lcps_prep.synth.lidar import Sweep
from lcps_prep.synth.raycast import cast, cone_candidates
from lcps_prep.synth.world import World

TRUTH_DIR = "synth_truth"


def move_points(world: World, points_global: np.ndarray, prim: np.ndarray, t1: float, t2: float) -> np.ndarray:
    """(N, 3) float64 global positions at t2 of surface points given at t1 on primitives prim (N,)
    (-1 = ground, static); each moving primitive carries its points rigidly."""
    out = np.array(points_global, dtype=np.float64, copy=True)
    c1, y1 = world.state(t1)
    c2, y2 = world.state(t2)
    k = np.maximum(prim, 0)
    m = (prim >= 0) & world.moving[k]
    if m.any():
        rel = out[m] - c1[k[m]]
        dyaw = y2[k[m]] - y1[k[m]]
        c, s = np.cos(dyaw), np.sin(dyaw)
        out[m, 0] = c2[k[m], 0] + c * rel[:, 0] - s * rel[:, 1]
        out[m, 1] = c2[k[m], 1] + s * rel[:, 0] + c * rel[:, 1]
        out[m, 2] = c2[k[m], 2] + rel[:, 2]
    return out


def true_pixels(world: World, sweep: Sweep, t1: float, t2: float, global_from_cam: np.ndarray,
                intrinsics: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each keyframe LiDAR point truly appears in a camera image taken at t2.

    Args:
        world: the scene; sweep: the keyframe sweep taken at t1 (seconds after the scene start).
        t2: the camera's time; global_from_cam: (4, 4) float64 camera pose at t2 (from the path,
            not from the JSON tables); intrinsics: (3, 3) float64 K; width, height: pixels.

    Returns:
        uv: (N, 2) float64 pixels (u right, v down, centres at integers), nan behind the camera.
        depth: (N,) float64 camera-frame z at t2, metres.
        visible: (N,) bool: depth > 0, inside the image and not occluded at t2.
    """
    p2 = move_points(world, sweep.points_global, sweep.prim, t1, t2)
    cam_from_global = np.linalg.inv(global_from_cam)
    p_cam = p2 @ cam_from_global[:3, :3].T + cam_from_global[:3, 3]
    depth = p_cam[:, 2]
    front = depth > 1e-6
    uv = np.full((p2.shape[0], 2), np.nan)
    uvw = p_cam[front] @ intrinsics.T
    uv[front] = uvw[:, :2] / uvw[:, 2:3]
    inside = front & (uv[:, 0] >= 0) & (uv[:, 0] <= width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= height - 1)
    visible = np.zeros(p2.shape[0], dtype=bool)
    idx = np.flatnonzero(inside)
    if idx.size:
        origin = global_from_cam[:3, 3]
        rel = p2[idx] - origin
        dist = np.linalg.norm(rel, axis=1)
        dirs = rel / dist[:, None]
        centre, yaw = world.state(t2)
        hits = cast(origin, dirs, world, centre, yaw, cone_candidates(origin, dirs, world, centre, float(dist.max())))
        visible[idx] = hits.t >= dist * (1 - 1e-7) - 1e-6
    return uv, depth, visible


def point_object_ids(sweep: Sweep) -> np.ndarray:
    """(N,) int32 object id of each point, matching the object-id images (0 = ground)."""
    return np.where(sweep.prim >= 0, sweep.prim + 1, GROUND_ID).astype(np.int32)


def load_truth(out_root: Path, lidar_token: str) -> dict:
    """The truth arrays of one keyframe (see the module docstring for the keys)."""
    path = Path(out_root) / TRUTH_DIR / f"{lidar_token}.npz"
    if not path.is_file():
        raise FileNotFoundError(f"No synth truth file {path}; was {out_root} written by generate_nuscenes?")
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def load_render(out_root: Path, cam_token: str) -> dict:
    """The object-id / general / depth images of one keyframe camera (write_truth_images=True)."""
    path = Path(out_root) / TRUTH_DIR / f"{cam_token}_render.npz"
    if not path.is_file():
        raise FileNotFoundError(f"No synth render truth {path}; generate with write_truth_images=True.")
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}
