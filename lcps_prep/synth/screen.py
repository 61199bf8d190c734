"""Conservative screen-space rectangles of the world's primitives for one camera.

A primitive can only be hit by pixels whose rays pass through its oriented bounding box. The box
is clipped against the camera's near plane (z = ``near``, camera frame) before projecting, so a
primitive straddling the plane still gets a finite rectangle instead of the whole image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lcps_prep.synth.world import World

NEAR = 1e-6
"""Camera-frame depth (metres) below which hits are ignored; nothing in the world is this close."""

_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
_EDGES = np.array([(i, j) for i in range(8) for j in range(i + 1, 8)
                   if np.count_nonzero(_SIGNS[i] != _SIGNS[j]) == 1])
"""(12, 2) corner index pairs of a box's edges."""


@dataclass(frozen=True)
class ScreenRects:
    """Per primitive: the pixels that may see it and a lower bound of its depth.

    Attributes:
        rect: (M, 4) int64 inclusive pixel bounds (v0, v1, u0, u1); empty when v0 > v1 or u0 > u1.
        zmin: (M,) float64 smallest camera-frame depth of any point of the primitive in front of
            the near plane, metres (inf when wholly behind it).
    """

    rect: np.ndarray
    zmin: np.ndarray

    def visible(self) -> np.ndarray:
        """(K,) int64 indices of primitives with a non-empty rectangle, in index order."""
        r = self.rect
        return np.flatnonzero((r[:, 0] <= r[:, 1]) & (r[:, 2] <= r[:, 3]))


def box_corners(world: World, centre: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(M, 8, 3) float64 global corners of every primitive's oriented bounding box (cylinders: the
    box of side 2r turned by yaw, which contains the cylinder for any yaw)."""
    local = _SIGNS[None] * world.half[:, None, :]
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    return np.stack([x, y, local[..., 2]], axis=-1) + centre[:, None, :]


def screen_rects(world: World, centre: np.ndarray, yaw: np.ndarray, cam_from_global: np.ndarray,
                 intrinsics: np.ndarray, width: int, height: int, near: float = NEAR) -> ScreenRects:
    """Bounding pixel rectangles of the primitives' boxes clipped to depth >= near.

    The clipped box is the convex hull of its corners in front of the plane and of its edges'
    crossings of the plane, so the projections of those points bound every visible hit; one
    pixel of margin covers round-off.

    Args:
        world, centre (M, 3), yaw (M,): the primitives and their poses now (``World.state``).
        cam_from_global: (4, 4) float64; intrinsics: (3, 3) float64 K without skew.
        width, height: image size, pixels (pixel centres at integers).
        near: metres.
    """
    corners = box_corners(world, centre, yaw) @ cam_from_global[:3, :3].T + cam_from_global[:3, 3]
    z = corners[..., 2]
    a, b = corners[:, _EDGES[:, 0]], corners[:, _EDGES[:, 1]]
    za, zb = z[:, _EDGES[:, 0]], z[:, _EDGES[:, 1]]
    crosses = (za - near) * (zb - near) < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(crosses, (near - za) / (zb - za), 0.0)
    cut = a + f[..., None] * (b - a)
    cut[..., 2] = near  # exactly on the plane, whatever the round-off of the interpolation
    pts = np.concatenate([corners, cut], axis=1)
    ok = np.concatenate([z >= near, crosses], axis=1)
    pz = np.where(ok, pts[..., 2], 1.0)
    u = intrinsics[0, 0] * pts[..., 0] / pz + intrinsics[0, 2]
    v = intrinsics[1, 1] * pts[..., 1] / pz + intrinsics[1, 2]
    big = 4.0 * (width + height) + 8.0  # keeps far-off-screen bounds finite before the int cast
    lo_u = np.clip(np.where(ok, u, np.inf).min(axis=1), -big, big)
    hi_u = np.clip(np.where(ok, u, -np.inf).max(axis=1), -big, big)
    lo_v = np.clip(np.where(ok, v, np.inf).min(axis=1), -big, big)
    hi_v = np.clip(np.where(ok, v, -np.inf).max(axis=1), -big, big)
    rect = np.stack([np.maximum(np.floor(lo_v) - 1, 0), np.minimum(np.ceil(hi_v) + 1, height - 1),
                     np.maximum(np.floor(lo_u) - 1, 0), np.minimum(np.ceil(hi_u) + 1, width - 1)],
                    axis=1).astype(np.int64)
    front = ok.any(axis=1)
    rect[~front] = (1, 0, 1, 0)
    zmin = np.where(ok, pts[..., 2], np.inf).min(axis=1)
    return ScreenRects(rect=rect, zmin=zmin)
