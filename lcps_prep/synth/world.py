"""The generated world of one scene: ground bands, static stuff and (partly moving) thing objects.

Every primitive is an oriented box (yaw about z) or a vertical cylinder standing on the ground
plane z = 0 (global frame, metres). Moving objects drive / walk along the road at constant speed,
so their pose is a smooth function of time and LiDAR and camera see the same motion.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from lcps_prep.synth import classes as C
from lcps_prep.synth.path import EgoPath

BOX, CYLINDER = 0, 1
ROAD_HALF, SIDEWALK_OUTER = 7.0, 10.0


@dataclass(frozen=True)
class World:
    """Primitives of one scene (M of them) and the ego path.

    Attributes:
        path: the ego path (road coordinates follow it).
        kind: (M,) int8 BOX or CYLINDER.
        cls: (M,) uint8 general class.
        instance: (M,) int32 panoptic instance id, 1.. for things (per scene), 0 for stuff.
        half: (M, 3) float64 half extents (box: length/2, width/2, height/2; cylinder: r, r, h/2).
        centre0: (M, 3) float64 global centre of static primitives, metres.
        yaw0: (M,) float64 heading of static primitives, radians.
        moving: (M,) bool.
        s0, d0, speed: (M,) float64 road coordinates at t = 0 and speed (m/s, negative = oncoming)
            of moving primitives (ignored for static ones).
        tint: (M,) float64 per-object brightness factor (1.0 for colour twins).
    """

    path: EgoPath
    kind: np.ndarray
    cls: np.ndarray
    instance: np.ndarray
    half: np.ndarray
    centre0: np.ndarray
    yaw0: np.ndarray
    moving: np.ndarray
    s0: np.ndarray
    d0: np.ndarray
    speed: np.ndarray
    tint: np.ndarray

    @property
    def size(self) -> int:
        """Number of primitives M."""
        return int(self.kind.shape[0])

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Poses of all primitives at t seconds after the scene start.

        Returns:
            centre: (M, 3) float64 global centres, metres.
            yaw: (M,) float64 headings, radians.
        """
        centre = self.centre0.copy()
        yaw = self.yaw0.copy()
        m = np.flatnonzero(self.moving)
        if m.size:
            s = self.s0[m] + self.speed[m] * t
            centre[m, :2] = self.path.point(s, self.d0[m])
            yaw[m] = self.path.heading(s) + np.where(self.speed[m] < 0, np.pi, 0.0)
        return centre, yaw

    def ground_class(self, xy: np.ndarray) -> np.ndarray:
        """(N,) uint8 general class of ground points xy (N, 2): road, sidewalk or terrain band."""
        _, d = self.path.road_coords(xy)
        return self.ground_class_of_offset(d)

    @staticmethod
    def ground_class_of_offset(d: np.ndarray) -> np.ndarray:
        """(N,) uint8 general class of ground points at lateral road offsets d (N,) metres."""
        ad = np.abs(d)
        return np.where(ad < ROAD_HALF, C.ROAD, np.where(ad < SIDEWALK_OUTER, C.SIDEWALK, C.TERRAIN)).astype(np.uint8)


class _Builder:
    """Collects primitives; static ones are placed by road coordinates."""

    def __init__(self, path: EgoPath, rng: np.random.Generator):
        self.path, self.rng, self.rows = path, rng, []

    def add(self, kind: int, cls: int, half: tuple, s: float, d: float, yaw_offset: float = 0.0,
            speed: float = 0.0, tint: float = 1.0) -> None:
        xy = self.path.point(np.array([s]), np.array([d]))[0]
        yaw = float(self.path.heading(np.array([s]))[0]) + yaw_offset
        self.rows.append((kind, cls, half, (xy[0], xy[1], half[2]), yaw, speed != 0.0, s, d, speed, tint))

    def twin_couple(self, s: float, d: float, yaw_offset: float = 0.0, speed: float = 0.0) -> None:
        """One thing of each class of every colour-twin pair: at (s, d) and (s, -d), same heading
        and motion; which class takes which side is a coin flip."""
        for pair in C.COLOUR_TWINS:
            first, second = pair if self.rng.uniform() < 0.5 else pair[::-1]
            self.thing(first, s, d, yaw_offset, speed)
            self.thing(second, s, -d, yaw_offset, speed)

    def thing(self, cls: int, s: float, d: float, yaw_offset: float = 0.0, speed: float = 0.0) -> None:
        twin = any(cls in pair for pair in C.COLOUR_TWINS)
        if cls in C.CYLINDER_SIZE:
            r, h = C.CYLINDER_SIZE[cls]
            self.add(CYLINDER, cls, (r, r, h / 2), s, d)
            return
        length, width, height = C.BOX_SIZE[cls]
        scale = 1.0 if twin else self.rng.uniform(0.9, 1.1)
        tint = 1.0 if twin else self.rng.uniform(0.8, 1.15)
        self.add(BOX, cls, (length * scale / 2, width * scale / 2, height * scale / 2), s, d,
                 yaw_offset, speed, tint)


def build_world(path: EgoPath, duration: float, n_moving: int, n_far: int, rng: np.random.Generator,
                n_twins: int = 0) -> World:
    """A street scene around the ego path for a scene of ``duration`` seconds.

    Colour twins come in mirrored couples: one of each class at the same road position s on
    opposite sides of the road (d and -d) with the same motion, the class of each side a coin flip.
    Both classes then have the same distances to the ego path, hence about the same number of LiDAR
    points in every scene; single twins placed one by one gave 4:1 point ratios that a colour-blind
    model turns into a class prior.

    Args:
        path: ego path.
        duration: seconds from the first to the last keyframe.
        n_moving: moving things (lane traffic, walking pedestrians).
        n_far: things 40-90 m ahead of / behind some ego position of the scene.
        rng: the scene's generator (the only randomness).
        n_twins: extra colour twins at mid range (15-40 m from some ego position): n_twins // 2
            mirrored couples, alternately driving in the lanes and parked.
    """
    b = _Builder(path, rng)
    length = path.speed * duration
    s_lo, s_hi = -70.0, length + 110.0
    for side in (-1.0, 1.0):
        s = s_lo
        while s < s_hi:  # building row
            blen, depth, height = rng.uniform(8, 22), rng.uniform(8, 14), rng.uniform(5, 18)
            inner = rng.uniform(15, 19)
            b.add(BOX, C.MANMADE, (blen / 2, depth / 2, height / 2), s + blen / 2, side * (inner + depth / 2),
                  tint=rng.uniform(0.75, 1.2))
            s += blen + rng.uniform(2, 9)
        s = s_lo + rng.uniform(0, 10)
        while s < s_hi:  # tree row on the terrain band
            r, h = rng.uniform(0.6, 1.4), rng.uniform(3, 7)
            b.add(CYLINDER, C.VEGETATION, (r, r, h / 2), s, side * rng.uniform(11.5, 13.5), tint=rng.uniform(0.8, 1.2))
            s += rng.uniform(9, 20)
    near = (C.CAR, C.CAR, C.TRUCK, C.TRAILER, C.BUS, C.CONSTRUCTION, C.MOTORCYCLE, C.CAR, C.TRAILER, C.TRUCK)
    twins = tuple(c for pair in C.COLOUR_TWINS for c in pair)
    slots = np.arange(-30.0, min(length + 60.0, 240.0), 11.0)
    for i, s in enumerate(slots):  # parked vehicles at the road edges
        side = 1.0 if i % 2 else -1.0
        if rng.uniform() < 0.8:
            cls = near[int(rng.integers(len(near)))]
            # Same-side slots are 22 m apart, so the couple's mirror sits midway between two of them.
            place = b.twin_couple if cls in twins else functools.partial(b.thing, cls)
            place(s + rng.uniform(-1, 1), side * 5.4, yaw_offset=float(rng.choice([0.0, np.pi])))
    for s in np.arange(-20.0, min(length + 50.0, 200.0), 6.0):  # sidewalk and kerb furniture
        side = float(rng.choice([-1.0, 1.0]))
        cls = (C.PEDESTRIAN, C.BICYCLE, C.BARRIER, C.CONE)[int(rng.integers(4))]
        d = {C.PEDESTRIAN: 8.6, C.BICYCLE: 8.8, C.BARRIER: 7.4, C.CONE: 6.6}[cls]
        b.thing(cls, s + rng.uniform(-1.5, 1.5), side * d, yaw_offset=rng.uniform(-0.3, 0.3))
    for i in range(n_moving):  # traffic and walkers along the road
        kind = i % 3
        if kind == 0:
            b.thing((C.CAR, C.MOTORCYCLE, C.BUS)[(i // 3) % 3], rng.uniform(-15, 35), 3.5,
                    speed=rng.uniform(4, 12))
        elif kind == 1:
            b.thing(C.CAR, rng.uniform(15, 80), -3.5, speed=-rng.uniform(6, 12))
        else:
            b.thing(C.PEDESTRIAN, rng.uniform(-10, 30), float(rng.choice([-8.6, 8.6])), speed=rng.uniform(1.0, 1.8))
    for i in range(n_twins // 2):  # mirrored twin couples at mid range, driving or parked
        s_ref = rng.uniform(0, length) if length > 0 else 0.0
        s = s_ref + float(rng.choice([-1.0, 1.0])) * rng.uniform(15, 40)
        if i % 2:
            b.twin_couple(s, 5.4, yaw_offset=float(rng.choice([0.0, np.pi])))
        else:
            b.twin_couple(s, 3.5, speed=float(rng.choice([-1.0, 1.0])) * rng.uniform(4, 10))
    far = (C.CAR, C.PEDESTRIAN, C.TRUCK, C.TRAILER, C.CONE, C.BARRIER)
    for i in range(n_far):  # far objects in the lanes / on the sidewalk
        s_ref = rng.uniform(0, length) if length > 0 else 0.0
        s = s_ref + float(rng.choice([-1.0, 1.0], p=[0.3, 0.7])) * rng.uniform(40, 90)
        cls = far[i % len(far)]
        d = float(rng.choice([-1.0, 1.0])) * (8.6 if cls == C.PEDESTRIAN else 3.5)
        b.thing(cls, s, d, yaw_offset=float(rng.choice([0.0, np.pi])))
    return _finish(path, b.rows)


def _finish(path: EgoPath, rows: list) -> World:
    kind = np.array([r[0] for r in rows], dtype=np.int8)
    cls = np.array([r[1] for r in rows], dtype=np.uint8)
    is_thing = np.isin(cls, C.THING_CLASSES)
    instance = np.zeros(len(rows), dtype=np.int32)
    instance[is_thing] = np.arange(1, int(is_thing.sum()) + 1, dtype=np.int32)
    return World(
        path=path, kind=kind, cls=cls, instance=instance,
        half=np.array([r[2] for r in rows], dtype=np.float64),
        centre0=np.array([r[3] for r in rows], dtype=np.float64),
        yaw0=np.array([r[4] for r in rows], dtype=np.float64),
        moving=np.array([r[5] for r in rows], dtype=bool),
        s0=np.array([r[6] for r in rows], dtype=np.float64),
        d0=np.array([r[7] for r in rows], dtype=np.float64),
        speed=np.array([r[8] for r in rows], dtype=np.float64),
        tint=np.array([r[9] for r in rows], dtype=np.float64),
    )
