"""Vectorised ray intersections with the ground plane, oriented boxes and vertical cylinders.

All rays of one call share an origin (a LiDAR or a camera centre). Directions need not be unit:
the hit parameter t is in units of the direction's length (unit directions: metres of range;
camera directions with camera-z = 1: depth).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from lcps_prep.synth.world import BOX, World

_EPS = 1e-9
GROUND, MISS = -1, -2


@dataclass(frozen=True)
class Hits:
    """First hits of N rays.

    Attributes:
        t: (N,) float64 ray parameter of the hit, inf on a miss.
        prim: (N,) int32 primitive index, GROUND (-1) or MISS (-2).
    """

    t: np.ndarray
    prim: np.ndarray


def ray_box(origin: np.ndarray, dirs: np.ndarray, centre: np.ndarray, yaw: float, half: np.ndarray) -> np.ndarray:
    """Slab intersection of rays (N, 3) from origin (3,) with one oriented box.

    Returns:
        (N,) float64 entry parameter (> 0), inf where missed or where the origin is inside.
    """
    c, s = np.cos(yaw), np.sin(yaw)
    rx, ry, rz = origin - centre
    local_o = (c * rx + s * ry, -s * rx + c * ry, rz)
    local_d = (c * dirs[:, 0] + s * dirs[:, 1], -s * dirs[:, 0] + c * dirs[:, 1], dirs[:, 2])
    tnear = np.full(dirs.shape[0], -np.inf)
    tfar = np.full(dirs.shape[0], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for o, d, h in zip(local_o, local_d, half):
            inv = 1.0 / d
            ta = (-h - o) * inv
            tb = (h - o) * inv
            # A ray parallel to a slab gives +-inf (inside / outside) or nan (exactly on its
            # plane); nan propagates into tnear and counts as a miss.
            np.maximum(tnear, np.minimum(ta, tb), out=tnear)
            np.minimum(tfar, np.maximum(ta, tb), out=tfar)
    return np.where((tnear <= tfar) & (tnear > _EPS), tnear, np.inf)


def ray_cylinder(origin: np.ndarray, dirs: np.ndarray, centre: np.ndarray, radius: float, half_height: float) -> np.ndarray:
    """Intersection of rays (N, 3) from origin (3,) with a closed vertical cylinder.

    Returns:
        (N,) float64 first hit parameter (> 0), inf where missed or where the origin is inside.
    """
    o = origin - centre
    dx, dy, dz = dirs[:, 0], dirs[:, 1], dirs[:, 2]
    a = dx * dx + dy * dy
    b = o[0] * dx + o[1] * dy
    cc = o[0] ** 2 + o[1] ** 2 - radius ** 2
    disc = b * b - a * cc
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
        ok_side = (disc >= 0) & (a > 0) & (t_side > _EPS) & (np.abs(o[2] + t_side * dz) <= half_height)
        cap_z = half_height if o[2] > 0 else -half_height
        t_cap = (cap_z - o[2]) / dz
        px, py = o[0] + t_cap * dx, o[1] + t_cap * dy
        ok_cap = (abs(o[2]) > half_height) & (t_cap > _EPS) & (px * px + py * py <= radius ** 2)
    return np.minimum(np.where(ok_side, t_side, np.inf), np.where(ok_cap, t_cap, np.inf))


def ray_ground(origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """(N,) float64 parameter of the hit with the plane z = 0 from above, inf otherwise."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -origin[2] / dirs[:, 2]
    return np.where((dirs[:, 2] < 0) & (origin[2] > 0) & (t > _EPS), t, np.inf)


def bounding_radius(world: World) -> np.ndarray:
    """(M,) float64 radius of each primitive's bounding sphere, metres."""
    h = world.half
    return np.where(world.kind == BOX, np.linalg.norm(h, axis=1), np.hypot(h[:, 0], h[:, 2]))


def cast(origin: np.ndarray, dirs: np.ndarray, world: World, centre: np.ndarray, yaw: np.ndarray,
         candidates: Callable[[int], "np.ndarray | None"]) -> Hits:
    """First hit of every ray among the ground plane and the world's primitives at one instant.

    Args:
        origin: (3,) float64 global ray origin, metres.
        dirs: (N, 3) float64 global ray directions.
        world: the scene; centre (M, 3) and yaw (M,) its primitive poses at the instant
            (from ``World.state``).
        candidates: primitive index -> ray indices that may hit it (None: skip it entirely);
            culling only, it must never drop a ray that hits.

    Returns:
        Hits of the N rays.
    """
    best_t = ray_ground(origin, dirs)
    prim = np.where(np.isfinite(best_t), GROUND, MISS).astype(np.int32)
    for k in range(world.size):
        idx = candidates(k)
        if idx is None or idx.size == 0:
            continue
        if world.kind[k] == BOX:
            t = ray_box(origin, dirs[idx], centre[k], float(yaw[k]), world.half[k])
        else:
            t = ray_cylinder(origin, dirs[idx], centre[k], float(world.half[k, 0]), float(world.half[k, 2]))
        closer = t < best_t[idx]
        sel = idx[closer]
        best_t[sel] = t[closer]
        prim[sel] = k
    return Hits(t=best_t, prim=prim)


def cone_candidates(origin: np.ndarray, dirs: np.ndarray, world: World, centre: np.ndarray,
                    max_t: float = np.inf) -> Callable[[int], "np.ndarray | None"]:
    """Culling by bounding sphere: rays whose direction is within the sphere's angular radius.

    Args:
        origin: (3,); dirs: (N, 3) any non-zero length; centre: (M, 3) primitive centres now.
        max_t: skip primitives whose sphere lies wholly beyond this distance (metres, unit dirs).
    """
    unit = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    radius = bounding_radius(world)
    everything = np.arange(dirs.shape[0])

    def select(k: int) -> "np.ndarray | None":
        rel = centre[k] - origin
        dist = float(np.linalg.norm(rel))
        if dist <= radius[k] * 1.001 + 1e-6:
            return everything
        if dist - radius[k] > max_t:
            return None
        cos_lim = np.sqrt(max(0.0, 1.0 - (radius[k] / dist) ** 2))
        return np.flatnonzero(unit @ (rel / dist) >= cos_lim - 1e-9)

    return select
