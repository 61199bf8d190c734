"""Read nuScenes sensor and label files: point clouds, lidarseg/panoptic labels, camera JPEGs."""

from __future__ import annotations

import zipfile
import zlib
from pathlib import Path

import cv2
import numpy as np

from lcps_prep.errors import PrepError

POINT_FIELDS = 5  # x, y, z, intensity, ring
POINT_BYTES = POINT_FIELDS * 4
NUM_GENERAL_CLASSES = 32


def read_points(path: Path, token: str) -> np.ndarray:
    """Load a LIDAR_TOP ``.pcd.bin``.

    Args:
        path: the file (raw little-endian float32 rows).
        token: its sample_data token, for messages.

    Returns:
        (N, 5) float32 ``x, y, z, intensity, ring``, LiDAR frame, metres.

    Raises:
        PrepError: missing, empty, or a size that is not a multiple of 20 bytes.
    """
    if not path.is_file():
        raise PrepError(
            f"{path}: point cloud of LIDAR_TOP sample_data {token!r} not found. "
            f"Extract the 'samples' (keyframe) archive into the dataset root."
        )
    size = path.stat().st_size
    if size == 0 or size % POINT_BYTES:
        raise PrepError(
            f"{path}: {size} bytes is not a positive multiple of {POINT_BYTES} "
            f"(float32 x, y, z, intensity, ring per point) for sample_data {token!r}; "
            f"the file is truncated or not a nuScenes .pcd.bin: re-download it."
        )
    return np.fromfile(path, dtype="<f4").reshape(-1, POINT_FIELDS).astype(np.float32, copy=False)


def _check_labels(labels: np.ndarray, num_points: int, path: Path, token: str, what: str) -> None:
    if labels.ndim != 1 or labels.shape[0] != num_points:
        raise PrepError(
            f"{path}: {what} of sample_data {token!r} has {labels.size} values, expected one per point "
            f"({num_points}). The labels belong to another point cloud or the file is damaged: re-download it."
        )


def read_lidarseg(path: Path, token: str, num_points: int) -> np.ndarray:
    """Load a ``<token>_lidarseg.bin``.

    Args:
        path: the file (uint8 per point).
        token: the LiDAR sample_data token.
        num_points: N of its point cloud.

    Returns:
        (N,) uint8 general classes 0..31.

    Raises:
        PrepError: missing file, wrong length, or class ids above 31.
    """
    if not path.is_file():
        raise PrepError(f"{path}: lidarseg labels of sample_data {token!r} not found; extract the lidarseg archive.")
    labels = np.fromfile(path, dtype=np.uint8)
    _check_labels(labels, num_points, path, token, "lidarseg")
    if labels.size and int(labels.max()) >= NUM_GENERAL_CLASSES:
        raise PrepError(
            f"{path}: lidarseg class {int(labels.max())} is outside the general classes 0..{NUM_GENERAL_CLASSES - 1}; "
            f"the file is not nuScenes lidarseg v1.0."
        )
    return labels


def read_panoptic(path: Path, token: str, num_points: int) -> np.ndarray:
    """Load a ``<token>_panoptic.npz`` (key ``data``).

    Args:
        path: the file.
        token: the LiDAR sample_data token.
        num_points: N of its point cloud.

    Returns:
        (N,) uint16 ``general_class * 1000 + instance_id``.

    Raises:
        PrepError: missing/unreadable file, no ``data`` key, wrong length or out-of-range values.
    """
    if not path.is_file():
        raise PrepError(f"{path}: panoptic labels of sample_data {token!r} not found; extract the panoptic archive.")
    try:
        loaded = np.load(path)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise PrepError(f"{path}: not a readable .npz ({exc}); re-download the panoptic labels.") from exc
    if not isinstance(loaded, np.lib.npyio.NpzFile):
        raise PrepError(f"{path}: expected an .npz archive with key 'data', found a plain array; re-download it.")
    try:
        with loaded as npz:
            keys = list(npz.files)
            raw = npz["data"] if "data" in keys else None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise PrepError(f"{path}: the .npz archive is damaged ({exc}); re-download the panoptic labels.") from None
    if raw is None:
        raise PrepError(f"{path}: expected key 'data' in the panoptic .npz, found {keys}; re-download it.")
    _check_labels(raw, num_points, path, token, "panoptic")
    if not np.issubdtype(raw.dtype, np.integer):
        raise PrepError(f"{path}: panoptic 'data' has dtype {raw.dtype}, expected an integer type (uint16).")
    if raw.size and (raw.min() < 0 or raw.max() >= NUM_GENERAL_CLASSES * 1000):
        raise PrepError(
            f"{path}: panoptic values must be general_class*1000+instance with class 0..{NUM_GENERAL_CLASSES - 1}, "
            f"found range [{raw.min()}, {raw.max()}]."
        )
    return raw.astype(np.uint16, copy=False)


def decode_image(path: Path, width: int | None = None, height: int | None = None) -> np.ndarray:
    """Decode a camera JPEG.

    Args:
        path: the image file.
        width, height: the size its sample_data record states, pixels (checked when given).

    Returns:
        (H, W, 3) uint8 RGB.

    Raises:
        PrepError: missing or undecodable file, or a size different from the stated one.
    """
    path = Path(path)
    if not path.is_file():
        raise PrepError(f"{path}: camera image not found; extract the 'samples' archive into the dataset root.")
    data = np.fromfile(path, dtype=np.uint8)
    # The pixels as stored: an EXIF orientation tag must not rotate them away from the calibration.
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if bgr is None:
        raise PrepError(f"{path}: OpenCV cannot decode this image ({data.size} bytes); the file is damaged: re-download it.")
    h, w = bgr.shape[:2]
    if (width is not None and w != width) or (height is not None and h != height):
        raise PrepError(
            f"{path}: image is {w}x{h} pixels but its sample_data record says {width}x{height}; "
            f"the calibration would not match the pixels. Use the original image file."
        )
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
