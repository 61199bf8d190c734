"""SemanticKITTI text and binary files: calib.txt, poses.txt, times.txt, velodyne .bin, .label."""

from __future__ import annotations

from pathlib import Path

import numpy as np

CALIB_KEYS = ("P0", "P1", "P2", "P3", "Tr")


def write_calib(path: Path, matrices: dict[str, np.ndarray]) -> None:
    """Write ``KEY: 12 numbers`` lines (3x4 row-major, ``%.12e`` as in KITTI) for P0..P3 and Tr.

    Args:
        matrices: "P0".."P3", "Tr" -> (3, 4) float64 (Tr: cam0_from_velo; a (4, 4) is cut to 3x4).
    """
    lines = []
    for key in CALIB_KEYS:
        m = np.asarray(matrices[key], dtype=np.float64)[:3, :4]
        lines.append(f"{key}: " + " ".join(f"{v:.12e}" for v in m.ravel()))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def write_poses(path: Path, poses: np.ndarray) -> None:
    """Write (F, 4, 4) float64 cam0 poses (first cam0 frame <- cam0 frame of each scan) as 12 numbers per line."""
    rows = np.asarray(poses, dtype=np.float64)[:, :3, :4].reshape(-1, 12)
    path.write_text("".join(" ".join(f"{v:.12e}" for v in row) + "\n" for row in rows), encoding="utf-8")


def read_poses(path: Path) -> np.ndarray:
    """(F, 4, 4) float64 poses from a poses.txt (12 numbers per line)."""
    rows = np.loadtxt(path, dtype=np.float64, ndmin=2)
    if rows.shape[1] != 12:
        raise ValueError(f"{path}: lines hold {rows.shape[1]} numbers, expected 12 (a 3x4 pose each).")
    out = np.tile(np.eye(4), (rows.shape[0], 1, 1))
    out[:, :3, :4] = rows.reshape(-1, 3, 4)
    return out


def write_times(path: Path, seconds: np.ndarray) -> None:
    """Write scan times (F,) in seconds, one ``%e`` per line (KITTI's format)."""
    path.write_text("".join(f"{t:e}\n" for t in np.asarray(seconds, dtype=np.float64)), encoding="utf-8")


def write_scan(path: Path, points: np.ndarray) -> None:
    """Write (N, 4) x, y, z, remission as raw little-endian float32 (velodyne .bin)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(np.ascontiguousarray(points, dtype="<f4").tobytes())


def write_label(path: Path, semantic: np.ndarray, instance: np.ndarray) -> None:
    """Write (N,) labels as little-endian uint32: ``instance << 16 | semantic`` (both < 65536)."""
    if semantic.size and (semantic.max() > 0xFFFF or instance.max() > 0xFFFF):
        raise ValueError(f"{path}: semantic / instance ids must be below 65536, got max "
                         f"{int(semantic.max())} / {int(instance.max())}.")
    path.parent.mkdir(parents=True, exist_ok=True)
    value = (instance.astype(np.uint32) << np.uint32(16)) | semantic.astype(np.uint32)
    path.write_bytes(value.astype("<u4").tobytes())
