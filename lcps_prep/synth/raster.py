"""First hits of every camera pixel: a running z-buffer over the primitives' screen rectangles.

Pixel rays are ``R @ (x_u, y_v, 1)`` with ``x_u = (u - cx) / fx`` and ``y_v = (v - cy) / fy``; in
any frame they are affine in x_u and y_v, so the rays of a pixel rectangle are outer sums of two
short vectors and no per-pixel direction array is ever built or gathered. The ray parameter is
the camera-frame depth (camera z of the direction is 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lcps_prep.synth.raycast import GROUND, MISS
from lcps_prep.synth.screen import NEAR, ScreenRects, screen_rects
from lcps_prep.synth.world import BOX, World

_EPS = 1e-9


@dataclass(frozen=True)
class PixelHits:
    """First hits of an H x W image.

    Attributes:
        depth: (H, W) float64 camera-frame depth of the hit, metres, inf on a miss.
        prim: (H, W) int32 primitive index, GROUND (-1) or MISS (-2).
        rects: the primitives' screen rectangles (reused by the shading pass).
        xs: (W,) float64 x_u; ys: (H,) float64 y_v (pixel ray slopes, camera frame).
    """

    depth: np.ndarray
    prim: np.ndarray
    rects: ScreenRects
    xs: np.ndarray
    ys: np.ndarray


def pixel_slopes(intrinsics: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """(W,) x_u and (H,) y_v float64 of the pixel centres (integer u, v) of a pinhole K.

    Raises:
        ValueError: K has skew or its last row is not (0, 0, 1).
    """
    if abs(intrinsics[0, 1]) > 0 or np.any(intrinsics[2] != (0.0, 0.0, 1.0)):
        raise ValueError(f"pixel rays need a pinhole K without skew, got {intrinsics.tolist()}.")
    xs = (np.arange(width) - intrinsics[0, 2]) / intrinsics[0, 0]
    ys = (np.arange(height) - intrinsics[1, 2]) / intrinsics[1, 1]
    return xs, ys


def ray_grid(a: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """(rows, cols) float64 ``a[0] * xs[None] + a[1] * ys[:, None] + a[2]`` for a (3,) row a."""
    return (a[0] * xs)[None, :] + (a[1] * ys + a[2])[:, None]


def _box_t(lo: np.ndarray, a: np.ndarray, half: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Slab entry depth of the rays of a rectangle into an axis-aligned box (local frame), inf on a miss."""
    tnear = tfar = None
    with np.errstate(divide="ignore", invalid="ignore"):
        for i in range(3):
            inv = 1.0 / ray_grid(a[i], xs, ys)
            ta = (-half[i] - lo[i]) * inv
            tb = (half[i] - lo[i]) * inv
            # nan (a ray in a slab plane) propagates through np.maximum and counts as a miss.
            near, far = np.minimum(ta, tb), np.maximum(ta, tb)
            tnear = near if tnear is None else np.maximum(tnear, near, out=tnear)
            tfar = far if tfar is None else np.minimum(tfar, far, out=tfar)
    return np.where((tnear <= tfar) & (tnear > _EPS), tnear, np.inf)


def _cylinder_t(lo: np.ndarray, a: np.ndarray, radius: float, hh: float, xs: np.ndarray,
                ys: np.ndarray) -> np.ndarray:
    """First hit depth of the rays of a rectangle with a vertical cylinder centred at the local origin."""
    dx, dy, dz = (ray_grid(a[i], xs, ys) for i in range(3))
    qa = dx * dx + dy * dy
    qb = lo[0] * dx + lo[1] * dy
    qc = lo[0] ** 2 + lo[1] ** 2 - radius ** 2
    disc = qb * qb - qa * qc
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = (-qb - np.sqrt(np.maximum(disc, 0.0))) / qa
        ok_side = (disc >= 0) & (qa > 0) & (t_side > _EPS) & (np.abs(lo[2] + t_side * dz) <= hh)
        t = np.where(ok_side, t_side, np.inf)
        if abs(lo[2]) > hh:  # only a camera above (below) the cylinder can see its top (bottom) cap
            t_cap = ((hh if lo[2] > 0 else -hh) - lo[2]) / dz
            px, py = lo[0] + t_cap * dx, lo[1] + t_cap * dy
            ok_cap = (t_cap > _EPS) & (px * px + py * py <= radius ** 2)
            t = np.minimum(t, np.where(ok_cap, t_cap, np.inf))
    return t


def local_frame(k: int, centre: np.ndarray, yaw: np.ndarray, rot: np.ndarray,
                origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera origin (3,) and ray rows (3, 3) in primitive k's local frame (``local_d = A @ (x, y, 1)``).

    The frame is centred on the primitive and turned by its yaw (cylinders too: their textures
    turn with them).
    """
    c, s = np.cos(yaw[k]), np.sin(yaw[k])
    body_from_global = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return body_from_global @ (origin - centre[k]), body_from_global @ rot


def first_hits(world: World, centre: np.ndarray, yaw: np.ndarray, global_from_cam: np.ndarray,
               intrinsics: np.ndarray, width: int, height: int) -> PixelHits:
    """First hit of every pixel ray among the ground plane z = 0 and the primitives.

    Args:
        world: the scene; centre (M, 3) float64 and yaw (M,) its primitive poses now.
        global_from_cam: (4, 4) float64 camera pose; intrinsics: (3, 3) float64 K for
            width x height pixels.

    Returns:
        PixelHits; hits nearer than ``screen.NEAR`` are ignored, ties go to the ground, then to
        the lower primitive index.
    """
    xs, ys = pixel_slopes(intrinsics, width, height)
    rot, origin = global_from_cam[:3, :3], global_from_cam[:3, 3]
    dz = ray_grid(rot[2], xs, ys)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = -origin[2] / dz
    ground_ok = (dz < 0) & (origin[2] > 0) & (t_ground > _EPS)
    depth = np.where(ground_ok, t_ground, np.inf)
    prim = np.where(ground_ok, GROUND, MISS).astype(np.int32)
    rects = screen_rects(world, centre, yaw, np.linalg.inv(global_from_cam), intrinsics, width, height)
    for k in rects.visible():
        v0, v1, u0, u1 = (int(x) for x in rects.rect[k])
        sub_t = depth[v0:v1 + 1, u0:u1 + 1]
        if rects.zmin[k] >= sub_t.max():  # wholly behind what the rectangle already shows
            continue
        lo, a = local_frame(int(k), centre, yaw, rot, origin)
        sx, sy = xs[u0:u1 + 1], ys[v0:v1 + 1]
        if world.kind[k] == BOX:
            t = _box_t(lo, a, world.half[k], sx, sy)
        else:
            t = _cylinder_t(lo, a, float(world.half[k, 0]), float(world.half[k, 2]), sx, sy)
        closer = (t < sub_t) & (t >= NEAR)
        np.copyto(sub_t, t, where=closer)
        np.copyto(prim[v0:v1 + 1, u0:u1 + 1], np.int32(k), where=closer)
    return PixelHits(depth=depth, prim=prim, rects=rects, xs=xs, ys=ys)
