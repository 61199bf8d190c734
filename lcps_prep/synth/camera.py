"""Camera rendering by ray casting every pixel: colour, object-id and depth images."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lcps_prep.synth import classes as C
from lcps_prep.synth.raycast import GROUND, MISS, cast, surface_normals
from lcps_prep.synth.world import World

_SUN = np.array([0.4, 0.3, 0.85]) / np.linalg.norm([0.4, 0.3, 0.85])
SKY_ID, GROUND_ID = -1, 0


@dataclass(frozen=True)
class Render:
    """One camera image and its truth.

    Attributes:
        colour: (H, W, 3) uint8 BGR.
        object_id: (H, W) int32: -1 sky, 0 ground, k + 1 for primitive k.
        general: (H, W) uint8 general class, 255 for sky.
        depth: (H, W) float32 camera-frame z, metres, 0 for sky.
    """

    colour: np.ndarray
    object_id: np.ndarray
    general: np.ndarray
    depth: np.ndarray


def pixel_directions(intrinsics: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H * W, 3) float64 camera-frame rays through pixel centres (integer u, v), z = 1, row-major."""
    if abs(intrinsics[0, 1]) > 0 or np.any(intrinsics[2] != (0.0, 0.0, 1.0)):
        raise ValueError(f"pixel_directions expects a pinhole K without skew, got {intrinsics.tolist()}.")
    out = np.empty((height, width, 3))
    out[..., 0] = ((np.arange(width) - intrinsics[0, 2]) / intrinsics[0, 0])[None, :]
    out[..., 1] = ((np.arange(height) - intrinsics[1, 2]) / intrinsics[1, 1])[:, None]
    out[..., 2] = 1.0
    return out.reshape(-1, 3)


def _box_corners(world: World, centre: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(M, 8, 3) float64 global corners of every primitive's oriented bounding box."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    local = signs[None] * world.half[:, None, :]
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    return np.stack([x, y, local[..., 2]], axis=-1) + centre[:, None, :]


def screen_candidates(world: World, centre: np.ndarray, yaw: np.ndarray, cam_from_global: np.ndarray,
                      intrinsics: np.ndarray, width: int, height: int):
    """Culling by the projected bounding box: a primitive wholly in front of the camera can only
    be hit by pixels inside the hull of its projected corners."""
    corners = _box_corners(world, centre, yaw) @ cam_from_global[:3, :3].T + cam_from_global[:3, 3]
    z = corners[..., 2]
    everything = np.arange(width * height)

    def select(k: int) -> "np.ndarray | None":
        if np.all(z[k] <= 1e-3):
            return None
        if np.any(z[k] <= 1e-3):
            return everything
        uvw = corners[k] @ intrinsics.T
        u, v = uvw[:, 0] / uvw[:, 2], uvw[:, 1] / uvw[:, 2]
        u0, u1 = max(int(np.floor(u.min())) - 1, 0), min(int(np.ceil(u.max())) + 1, width - 1)
        v0, v1 = max(int(np.floor(v.min())) - 1, 0), min(int(np.ceil(v.max())) + 1, height - 1)
        if u0 > u1 or v0 > v1:
            return None
        return (np.arange(v0, v1 + 1)[:, None] * width + np.arange(u0, u1 + 1)[None, :]).ravel()

    return select


def _texture(world: World, general: np.ndarray, prim: np.ndarray, p: np.ndarray,
             centre: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(N,) float64 brightness factor of the per-class pattern at global hit points p (N, 3)."""
    f = np.ones(p.shape[0])
    k = np.maximum(prim, 0)
    rel = p - centre[k]
    c, s = np.cos(yaw[k]), np.sin(yaw[k])
    lx, ly = c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]
    lz = p[:, 2]
    height = 2 * world.half[k, 2]
    patterns = sorted(set(C.TEXTURE.values()))
    code_of = np.array([patterns.index(C.TEXTURE[g]) if g in C.TEXTURE else -1 for g in range(256)], dtype=np.int16)
    codes = code_of[general]
    m = codes == patterns.index("lanes")
    if m.any():
        s_, d_ = world.path.road_coords(p[m, :2])
        mark = ((np.abs(np.abs(d_) - 1.75) < 0.1) & (np.mod(s_, 6.0) < 3.0)) | (np.abs(np.abs(d_) - 6.7) < 0.1)
        f[m] = np.where(mark, 2.6, 0.92 + 0.08 * np.sin(3.1 * p[m, 0]) * np.sin(2.7 * p[m, 1]))
    m = codes == patterns.index("tiles")
    if m.any():
        s_, d_ = world.path.road_coords(p[m, :2])
        f[m] = np.where((np.mod(s_, 1.0) < 0.06) | (np.mod(d_, 1.0) < 0.06), 0.7, 1.0)
    m = codes == patterns.index("noise")
    f[m] = 0.8 + 0.2 * np.sin(1.7 * p[m, 0]) * np.sin(2.3 * p[m, 1])
    m = codes == patterns.index("windows")
    if m.any():
        along = np.where(np.abs(lx[m]) * world.half[k[m], 1] > np.abs(ly[m]) * world.half[k[m], 0], ly[m], lx[m])
        win = (np.mod(along, 3.0) > 0.8) & (np.mod(along, 3.0) < 2.2) & (np.mod(lz[m], 3.2) > 1.0) & (np.mod(lz[m], 3.2) < 2.4)
        f[m] = np.where(win, 0.45, 1.0)
    m = codes == patterns.index("leaves")
    f[m] = 0.75 + 0.25 * np.sin(6.0 * lz[m]) * np.cos(5.0 * np.arctan2(ly[m], lx[m]))
    m = codes == patterns.index("stripes_h")
    f[m] = np.where(lz[m] < 0.45 * height[m], 0.55, np.where(lz[m] > 0.85 * height[m], 1.35, 1.0))
    m = codes == patterns.index("stripes_d")
    f[m] = np.where(np.mod(lx[m] + ly[m] + lz[m], 0.6) < 0.3, 0.3, 1.0)
    m = codes == patterns.index("bands")
    f[m] = np.where(np.abs(lz[m] - 0.5 * height[m]) < 0.1 * height[m], 2.2, 1.0)
    m = codes == patterns.index("windows_low")
    f[m] = np.where(lz[m] > 0.65 * height[m], 0.45, 1.0)
    m = codes == patterns.index("panels")
    f[m] = np.where(np.mod(lx[m], 1.0) < 0.08, 0.7, 1.0)
    return f


def render_camera(world: World, t: float, global_from_cam: np.ndarray, intrinsics: np.ndarray,
                  width: int, height: int) -> Render:
    """Ray cast every pixel from the camera pose at t with the world frozen at t.

    Args:
        world: the scene; t: seconds after the scene start (the camera's own timestamp).
        global_from_cam: (4, 4) float64 camera pose at t (global_from_ego(t) @ ego_from_cam).
        intrinsics: (3, 3) float64 K for width x height pixels.

    Returns:
        Render (colour, object ids, classes, depth) of height x width pixels.
    """
    rot, origin = global_from_cam[:3, :3], global_from_cam[:3, 3]
    dirs = pixel_directions(intrinsics, width, height) @ rot.T  # camera z = 1: t is depth
    centre, yaw = world.state(t)
    cam_from_global = np.linalg.inv(global_from_cam)
    hits = cast(origin, dirs, world, centre, yaw,
                screen_candidates(world, centre, yaw, cam_from_global, intrinsics, width, height))
    hit = hits.prim != MISS
    k = np.maximum(hits.prim, 0)
    p = origin + np.where(hit, hits.t, 0.0)[:, None] * dirs
    general = np.where(hits.prim >= 0, world.cls[k], 255).astype(np.uint8)
    ground = hits.prim == GROUND
    general[ground] = world.ground_class(p[ground, :2])
    base = np.zeros((256, 3))
    for g, bgr in C.COLOUR_BGR.items():
        base[g] = bgr
    shade = 0.55 + 0.45 * np.clip(surface_normals(world, centre, yaw, hits.prim, p) @ _SUN, 0.0, 1.0)
    tint = np.where(hits.prim >= 0, world.tint[k], 1.0)
    factor = np.where(hit, _texture(world, general, hits.prim, p, centre, yaw) * shade * tint, 0.0)
    colour = base[general] * factor[:, None]
    rows = np.repeat(np.arange(height), width) / max(height - 1, 1)
    sky = np.array(C.SKY_BGR, dtype=np.float64)[None] * (1.05 - 0.25 * rows[:, None])
    colour = np.where(hit[:, None], colour, sky)
    object_id = np.where(hits.prim >= 0, hits.prim + 1, np.where(ground, GROUND_ID, SKY_ID)).astype(np.int32)
    depth = np.where(hit, hits.t, 0.0).astype(np.float32)
    return Render(
        colour=np.clip(np.rint(colour), 0, 255).astype(np.uint8).reshape(height, width, 3),
        object_id=object_id.reshape(height, width), general=general.reshape(height, width),
        depth=depth.reshape(height, width),
    )
