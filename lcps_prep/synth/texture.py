"""Per-class brightness patterns painted on the world's surfaces (camera only, see classes.TEXTURE)."""

from __future__ import annotations

from typing import Callable

import numpy as np

RoadCoords = Callable[[], "tuple[np.ndarray, np.ndarray]"]


def pattern_factor(name: str, gx: np.ndarray, gy: np.ndarray, gz: np.ndarray, lx: np.ndarray, ly: np.ndarray,
                   half: np.ndarray, road: RoadCoords) -> np.ndarray:
    """(n,) float64 brightness factor of pattern ``name`` at n surface points of one surface.

    Args:
        gx, gy, gz: (n,) float64 global coordinates, metres (z is also the height above ground).
        lx, ly: (n,) float64 coordinates along the primitive's length / width axes relative to its
            centre, metres (unused by the ground patterns).
        half: (3,) float64 half extents of the primitive (unused by the ground patterns).
        road: returns the points' (s, d) road coordinates (called only by the patterns that need them).
    """
    height = 2.0 * half[2]
    if name == "lanes":
        s_, d_ = road()
        mark = ((np.abs(np.abs(d_) - 1.75) < 0.1) & (np.mod(s_, 6.0) < 3.0)) | (np.abs(np.abs(d_) - 6.7) < 0.1)
        return np.where(mark, 2.6, 0.92 + 0.08 * np.sin(3.1 * gx) * np.sin(2.7 * gy))
    if name == "tiles":
        s_, d_ = road()
        return np.where((np.mod(s_, 1.0) < 0.06) | (np.mod(d_, 1.0) < 0.06), 0.7, 1.0)
    if name == "noise":
        return 0.8 + 0.2 * np.sin(1.7 * gx) * np.sin(2.3 * gy)
    if name == "windows":
        along = np.where(np.abs(lx) * half[1] > np.abs(ly) * half[0], ly, lx)
        m_along, m_z = np.mod(along, 3.0), np.mod(gz, 3.2)
        return np.where((m_along > 0.8) & (m_along < 2.2) & (m_z > 1.0) & (m_z < 2.4), 0.45, 1.0)
    if name == "leaves":
        return 0.75 + 0.25 * np.sin(6.0 * gz) * np.cos(5.0 * np.arctan2(ly, lx))
    if name == "stripes_h":
        return np.where(gz < 0.45 * height, 0.55, np.where(gz > 0.85 * height, 1.35, 1.0))
    if name == "stripes_d":
        return np.where(np.mod(lx + ly + gz, 0.6) < 0.3, 0.3, 1.0)
    if name == "bands":
        return np.where(np.abs(gz - 0.5 * height) < 0.1 * height, 2.2, 1.0)
    if name == "windows_low":
        return np.where(gz > 0.65 * height, 0.45, 1.0)
    if name == "panels":
        # Vertical seams every metre along the face: on the end faces lx is +-half[0] exactly, so
        # the seams run along ly there (mod of lx would flip with round-off over the whole face).
        along = np.where(np.abs(lx) * half[1] > np.abs(ly) * half[0], ly, lx)
        return np.where(np.mod(along, 1.0) < 0.08, 0.7, 1.0)
    return np.ones(gx.shape[0])
