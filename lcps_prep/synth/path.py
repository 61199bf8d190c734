"""The ego path: a circular arc (a line when the yaw rate is 0) and its (s, d) road coordinates.

Global frame: z up, metres. ``s`` is arc length along the path from the scene start, ``d`` the
signed lateral offset, positive to the left of the driving direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EgoPath:
    """Constant speed and yaw rate from a start pose.

    Attributes:
        start_xy: (2,) float64 global position at t = 0, metres.
        start_yaw: heading at t = 0, radians (0 = global +x).
        speed: m/s along the path.
        yaw_rate: rad/s (curvature = yaw_rate / speed).
    """

    start_xy: tuple[float, float]
    start_yaw: float
    speed: float
    yaw_rate: float

    @property
    def curvature(self) -> float:
        """1/m, signed (positive turns left)."""
        return self.yaw_rate / self.speed if self.speed > 0 else 0.0

    def heading(self, s: np.ndarray) -> np.ndarray:
        """(N,) float64 heading in radians at arc lengths s (N,) metres."""
        return self.start_yaw + self.curvature * np.asarray(s, dtype=np.float64)

    def point(self, s: np.ndarray, d: np.ndarray) -> np.ndarray:
        """(N, 2) float64 global xy of road coordinates s, d (N,) metres."""
        s = np.asarray(s, dtype=np.float64)
        d = np.asarray(d, dtype=np.float64)
        p0 = np.asarray(self.start_xy, dtype=np.float64)
        k = self.curvature
        psi = self.heading(s)
        if abs(k) < 1e-12:
            on_path = p0 + s[..., None] * np.array([np.cos(self.start_yaw), np.sin(self.start_yaw)])
        else:
            r = 1.0 / k
            centre = p0 + r * np.array([-np.sin(self.start_yaw), np.cos(self.start_yaw)])
            on_path = centre + r * np.stack([np.sin(psi), -np.cos(psi)], axis=-1)
        normal = np.stack([-np.sin(psi), np.cos(psi)], axis=-1)
        return on_path + d[..., None] * normal

    def road_coords(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s, d) of global points xy (N, 2); the inverse of ``point`` within half a turn."""
        q = np.asarray(xy, dtype=np.float64)
        p0 = np.asarray(self.start_xy, dtype=np.float64)
        k = self.curvature
        if abs(k) < 1e-12:
            t0 = np.array([np.cos(self.start_yaw), np.sin(self.start_yaw)])
            n0 = np.array([-t0[1], t0[0]])
            return (q - p0) @ t0, (q - p0) @ n0
        r = 1.0 / k
        centre = p0 + r * np.array([-np.sin(self.start_yaw), np.cos(self.start_yaw)])
        rel = q - centre
        dist = np.hypot(rel[..., 0], rel[..., 1])
        sg = np.sign(r)
        psi = np.arctan2(sg * rel[..., 0], -sg * rel[..., 1])
        dpsi = np.mod(psi - self.start_yaw + np.pi, 2 * np.pi) - np.pi
        return dpsi / k, sg * (abs(r) - dist)

    def ego_pose(self, t: float) -> tuple[np.ndarray, float]:
        """Global ego position (3,) float64 (z = 0) and yaw (radians) at t seconds."""
        s = np.array([self.speed * t])
        xy = self.point(s, np.zeros(1))[0]
        return np.array([xy[0], xy[1], 0.0]), float(self.heading(s)[0])


def yaw_matrix(yaw: float) -> np.ndarray:
    """(3, 3) float64 rotation about +z by yaw radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_quaternion(yaw: float) -> list[float]:
    """[w, x, y, z] of a rotation about +z by yaw radians."""
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def pose_matrix(position: np.ndarray, yaw: float) -> np.ndarray:
    """(4, 4) float64 ``global_from_body`` of a body at position (3,) with heading yaw."""
    out = np.eye(4)
    out[:3, :3] = yaw_matrix(yaw)
    out[:3, 3] = position
    return out
