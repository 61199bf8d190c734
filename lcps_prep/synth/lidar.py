"""A spinning LiDAR (default the 32-beam LIDAR_TOP): ray directions, the instantaneous sweep, points and labels.

Sweeps fire at jittered azimuths (:mod:`lcps_prep.synth.firing`), not on an exact angular lattice.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from lcps_prep.synth import classes as C
from lcps_prep.synth.firing import firing_azimuths
from lcps_prep.synth.raycast import GROUND, bounding_radius, cast
from lcps_prep.synth.rig import LIDAR_ELEVATIONS_DEG
from lcps_prep.synth.world import World


@dataclass(frozen=True)
class Sweep:
    """One LiDAR sweep, treated as instantaneous at its timestamp t1 (no rolling shutter).

    Attributes:
        points: (N, 5) float32 x, y, z (LiDAR frame at t1, metres), intensity (0..255), ring (0..R-1).
        general: (N,) uint8 general class.
        prim: (N,) int32 primitive index hit, -1 for the ground.
        points_global: (N, 3) float64 exact hit points, global frame at t1, metres.
    """

    points: np.ndarray
    general: np.ndarray
    prim: np.ndarray
    points_global: np.ndarray


def beam_directions(azimuth_steps: int, elevations_deg: np.ndarray = LIDAR_ELEVATIONS_DEG,
                    azimuths: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Unit ray directions in the LiDAR frame, azimuth-major (each azimuth step holds all rings).

    Args:
        azimuth_steps: A, azimuth steps per turn.
        elevations_deg: (R,) beam elevations, degrees, ring r = elevations_deg[r] (default: the
            32-beam LIDAR_TOP, ring 0 lowest at -30.67 deg).
        azimuths: (A, R) float64 azimuth of each ring at each step, radians from +x towards +y
            (``firing_azimuths``), or None for the exact lattice ``j * 2 pi / A``.

    Returns:
        dirs: (A * R, 3) float64 unit vectors.
        ring: (A * R,) float32 beam index.

    Raises:
        ValueError: when ``azimuths`` is not (A, R).
    """
    el = np.radians(np.asarray(elevations_deg, dtype=np.float64))
    if azimuths is None:
        az_g = np.broadcast_to((np.arange(azimuth_steps) * (2 * np.pi / azimuth_steps))[:, None],
                               (azimuth_steps, el.size))
    elif azimuths.shape != (azimuth_steps, el.size):
        raise ValueError(f"beam_directions: azimuths must be ({azimuth_steps}, {el.size}) (steps, rings); "
                         f"got {azimuths.shape}")
    else:
        az_g = azimuths
    el_g = np.broadcast_to(el[None, :], az_g.shape)
    dirs = np.stack([np.cos(el_g) * np.cos(az_g), np.cos(el_g) * np.sin(az_g), np.sin(el_g)], axis=-1)
    ring = np.broadcast_to(np.arange(el.size, dtype=np.float32), az_g.shape)
    return dirs.reshape(-1, 3), ring.reshape(-1).copy()


def beam_candidates(global_from_lidar: np.ndarray, world: World, centre: np.ndarray, azimuth_steps: int,
                    elevations_deg: np.ndarray, max_range: float,
                    azimuths: np.ndarray | None = None) -> Callable[[int], "np.ndarray | None"]:
    """Culling for ``cast`` on the azimuth-major beam grid: the rays whose azimuth and elevation
    fall within the primitive's bounding sphere as seen from the LiDAR (a conservative superset).

    Every point of a sphere at horizontal distance rho > r (LiDAR frame) lies within asin(r / rho)
    of the centre's azimuth, and within asin(r / dist) of its elevation; a ray keeps its azimuth
    and elevation along its length, so no ray outside both windows can hit the primitive.
    ``azimuths`` are those given to ``beam_directions`` (None: the exact lattice); the azimuth
    window of the steps widens by how far they stray from the lattice.
    """
    el = np.radians(np.asarray(elevations_deg, dtype=np.float64))
    n_rings = el.size
    step = 2 * np.pi / azimuth_steps
    # firing azimuths lie within [j + off_lo, j + off_hi] steps of step j
    off_lo, off_hi = 0.0, 0.0
    if azimuths is not None:
        off = azimuths / step - np.arange(azimuth_steps)[:, None]
        off_lo, off_hi = float(off.min()), float(off.max())
    rel = (centre - global_from_lidar[:3, 3]) @ global_from_lidar[:3, :3]  # LiDAR frame
    radius = bounding_radius(world)
    dist = np.linalg.norm(rel, axis=1)
    rho = np.hypot(rel[:, 0], rel[:, 1])
    everything = np.arange(azimuth_steps * n_rings)

    def select(k: int) -> "np.ndarray | None":
        r = radius[k] * 1.001 + 1e-6
        if dist[k] - r > max_range:
            return None
        if dist[k] <= r:
            return everything
        el_c, half_el = np.arcsin(rel[k, 2] / dist[k]), np.arcsin(r / dist[k])
        rings = np.flatnonzero(np.abs(el - el_c) <= half_el + 1e-9)
        if rho[k] <= r:
            az = np.arange(azimuth_steps)
        else:
            az_c, half_az = np.arctan2(rel[k, 1], rel[k, 0]), np.arcsin(r / rho[k])
            lo = int(np.floor((az_c - half_az) / step - off_hi)) - 1
            hi = int(np.ceil((az_c + half_az) / step - off_lo)) + 1
            az = np.arange(lo, hi + 1) % azimuth_steps if hi - lo + 1 < azimuth_steps else np.arange(azimuth_steps)
        return (az[:, None] * n_rings + rings[None, :]).ravel()

    return select


def lidar_sweep(world: World, t: float, global_from_lidar: np.ndarray, azimuth_steps: int,
                max_range: float, intensity_noise: float, rng: np.random.Generator,
                elevations_deg: np.ndarray = LIDAR_ELEVATIONS_DEG) -> Sweep:
    """Ray cast one sweep from the LiDAR pose at t with the world frozen at t.

    Args:
        world: the scene; t: seconds after the scene start.
        global_from_lidar: (4, 4) float64 LiDAR pose at t.
        azimuth_steps: azimuth steps per turn; max_range: metres (farther hits are dropped).
        intensity_noise: std of the Gaussian intensity noise, identical for every class.
        rng: draws the firing azimuths (``firing_azimuths``), then the intensity noise.
        elevations_deg: (R,) beam elevations (default the 32-beam LIDAR_TOP).

    Returns:
        Sweep with only the rays that hit something within max_range.
    """
    azimuths = firing_azimuths(azimuth_steps, len(elevations_deg), rng)
    dirs_l, ring = beam_directions(azimuth_steps, elevations_deg, azimuths)
    rot, origin = global_from_lidar[:3, :3], global_from_lidar[:3, 3]
    dirs_g = dirs_l @ rot.T
    centre, yaw = world.state(t)
    select = beam_candidates(global_from_lidar, world, centre, azimuth_steps, elevations_deg, max_range, azimuths)
    hits = cast(origin, dirs_g, world, centre, yaw, select)
    keep = np.flatnonzero(hits.t <= max_range)
    rng_t = hits.t[keep]
    prim = hits.prim[keep]
    p_global = origin + rng_t[:, None] * dirs_g[keep]
    general = np.where(prim == GROUND, 0, world.cls[np.maximum(prim, 0)]).astype(np.uint8)
    ground = prim == GROUND
    general[ground] = world.ground_class(p_global[ground, :2])
    base = np.array([C.INTENSITY.get(i, 10.0) for i in range(32)])[general]
    intensity = np.rint(np.clip(base + rng.normal(0.0, intensity_noise, keep.size), 0, 255))
    points = np.empty((keep.size, 5), dtype=np.float32)
    points[:, :3] = rng_t[:, None] * dirs_l[keep]  # exact in the LiDAR frame, no transform round-off
    points[:, 3] = intensity
    points[:, 4] = ring[keep]
    return Sweep(points=points, general=general, prim=prim, points_global=p_global)


def panoptic_labels(world: World, sweep: Sweep) -> np.ndarray:
    """(N,) uint16 ``general * 1000 + instance`` (instance 0 for stuff and the ground)."""
    inst = np.where(sweep.prim >= 0, world.instance[np.maximum(sweep.prim, 0)], 0)
    return (sweep.general.astype(np.uint16) * 1000 + inst.astype(np.uint16)).astype(np.uint16)
