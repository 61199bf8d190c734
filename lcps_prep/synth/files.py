"""Deterministic binary writers (same bytes for the same arrays)."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import cv2
import numpy as np


def write_npz(path: Path, **arrays: np.ndarray) -> None:
    """Compressed .npz readable by np.load, with fixed zip timestamps (np.savez stamps the clock)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for name, arr in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, buf.getvalue(), compresslevel=1)


def write_jpeg(path: Path, image_bgr: np.ndarray, quality: int) -> None:
    """Write an (H, W, 3) uint8 BGR image as JPEG; raise OSError naming the path on failure."""
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".jpg", image_bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise OSError(f"cv2 could not encode the JPEG for {path}.")
    path.write_bytes(buf.tobytes())


def write_png(path: Path, image: np.ndarray) -> None:
    """Write a uint8 image as PNG."""
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"cv2 could not encode the PNG for {path}.")
    path.write_bytes(buf.tobytes())


def write_points(path: Path, points: np.ndarray) -> None:
    """Write (N, 5) points as raw little-endian float32 (nuScenes .pcd.bin)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(np.ascontiguousarray(points, dtype="<f4").tobytes())
