"""Camera rendering by ray casting every pixel: colour, object-id and depth images.

Hits come from a z-buffer over the primitives' screen rectangles (``raster.first_hits``); shading
then runs once per visible primitive on its own pixels, so every per-pixel quantity (normal,
texture, tint) is computed with that primitive's scalar parameters and nothing is gathered.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lcps_prep.synth import classes as C
from lcps_prep.synth.raster import first_hits, local_frame
from lcps_prep.synth.raycast import GROUND, MISS
from lcps_prep.synth.texture import pattern_factor
from lcps_prep.synth.world import BOX, World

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


def _shade(dot: np.ndarray) -> np.ndarray:
    """Lambert-like brightness of surfaces whose unit normal has ``dot`` with the sun direction."""
    return 0.55 + 0.45 * np.clip(dot, 0.0, 1.0)


def _primitive_shade(world: World, k: int, lx: np.ndarray, ly: np.ndarray, lz: np.ndarray,
                     sun_local: np.ndarray) -> np.ndarray:
    """(n,) shading of n hit points (local frame of primitive k, centre at the origin, metres)."""
    half = world.half[k]
    if world.kind[k] == BOX:
        ratio = np.stack([np.abs(lx) / half[0], np.abs(ly) / half[1], np.abs(lz) / half[2]])
        axis = np.argmax(ratio, axis=0)  # the face hit is the one whose slab is tightest
        comp = np.choose(axis, (lx, ly, lz))
        return _shade(np.sign(comp) * sun_local[axis])
    radial = np.hypot(lx, ly)
    side = radial / half[0] >= np.abs(lz) / half[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        side_dot = (lx * sun_local[0] + ly * sun_local[1]) / np.maximum(radial, 1e-12)
    return _shade(np.where(side, side_dot, np.sign(lz) * sun_local[2]))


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
    centre, yaw = world.state(t)
    hits = first_hits(world, centre, yaw, global_from_cam, intrinsics, width, height)
    rot, origin = global_from_cam[:3, :3], global_from_cam[:3, 3]
    xs, ys = hits.xs, hits.ys
    factor = np.zeros((height, width))
    general = np.full((height, width), 255, dtype=np.uint8)

    gv, gu = np.nonzero(hits.prim == GROUND)
    if gv.size:
        tg = hits.depth[gv, gu]
        gx = origin[0] + tg * (rot[0, 0] * xs[gu] + rot[0, 1] * ys[gv] + rot[0, 2])
        gy = origin[1] + tg * (rot[1, 0] * xs[gu] + rot[1, 1] * ys[gv] + rot[1, 2])
        s_, d_ = world.path.road_coords(np.stack([gx, gy], axis=1))
        band = world.ground_class_of_offset(d_)
        f = np.empty(gv.size)
        for cls in np.unique(band):
            m = band == cls
            f[m] = pattern_factor(C.TEXTURE.get(int(cls), "plain"), gx[m], gy[m], np.zeros(int(m.sum())),
                                  gx[m], gy[m], np.ones(3), lambda m=m: (s_[m], d_[m]))
        factor[gv, gu] = f * _shade(np.array(_SUN[2]))
        general[gv, gu] = band

    counts = np.bincount(hits.prim[hits.prim >= 0], minlength=world.size)
    for k in np.flatnonzero(counts):
        k = int(k)
        v0, v1, u0, u1 = (int(x) for x in hits.rects.rect[k])
        vv, uu = np.nonzero(hits.prim[v0:v1 + 1, u0:u1 + 1] == k)
        vv += v0
        uu += u0
        tk = hits.depth[vv, uu]
        lo, a = local_frame(k, centre, yaw, rot, origin)
        x, y = xs[uu], ys[vv]
        lx, ly, lz = (lo[i] + tk * (a[i, 0] * x + a[i, 1] * y + a[i, 2]) for i in range(3))
        sun_local = a @ (rot.T @ _SUN)  # body_from_global @ sun
        gz = lz + centre[k, 2]
        gx, gy = (origin[i] + tk * (rot[i, 0] * x + rot[i, 1] * y + rot[i, 2]) for i in range(2))
        cls = int(world.cls[k])
        f = pattern_factor(C.TEXTURE.get(cls, "plain"), gx, gy, gz, lx, ly, world.half[k],
                           lambda: world.path.road_coords(np.stack([gx, gy], axis=1)))
        factor[vv, uu] = f * _primitive_shade(world, k, lx, ly, lz, sun_local) * world.tint[k]
        general[vv, uu] = cls

    hit = hits.prim != MISS
    # float32 is plenty for 8-bit colour (it only moves values that round at exactly .5).
    base = np.zeros((256, 3), dtype=np.float32)
    for g, bgr in C.COLOUR_BGR.items():
        base[g] = bgr
    fade = 1.05 - 0.25 * np.arange(height) / max(height - 1, 1)
    sky_rows = np.asarray(C.SKY_BGR, dtype=np.float64)[None] * fade[:, None]
    colour = base[general]
    colour *= factor.astype(np.float32)[..., None]
    np.copyto(colour, np.broadcast_to(sky_rows.astype(np.float32)[:, None, :], colour.shape), where=~hit[..., None])
    np.rint(colour, out=colour)
    np.clip(colour, 0, 255, out=colour)
    return Render(
        colour=colour.astype(np.uint8),
        object_id=(hits.prim + 1).astype(np.int32),  # GROUND -> 0 (GROUND_ID), MISS -> -1 (SKY_ID)
        general=general,
        depth=np.where(hit, hits.depth, 0.0).astype(np.float32),
    )
