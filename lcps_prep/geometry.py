"""Rigid transforms and pinhole projection. Pure functions: inputs are never modified."""

from __future__ import annotations

import numpy as np
from pyquaternion import Quaternion


def quaternion_rotation(wxyz: "np.ndarray | list[float]", where: str = "quaternion") -> np.ndarray:
    """Rotation matrix of a nuScenes quaternion.

    Args:
        wxyz: (4,) ``[w, x, y, z]``, any non-zero norm (it is normalised).
        where: names the record in the error message.

    Returns:
        (3, 3) float64 rotation matrix.

    Raises:
        ValueError: non-finite values or zero norm.
    """
    q = np.asarray(wxyz, dtype=np.float64)
    if q.shape != (4,):
        raise ValueError(f"{where}: expected a quaternion [w, x, y, z] of 4 numbers, got shape {q.shape}.")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"{where}: quaternion {q.tolist()} has non-finite values; fix the record.")
    norm = float(np.linalg.norm(q))
    if norm < 1e-12:
        raise ValueError(f"{where}: quaternion {q.tolist()} has zero norm; it describes no rotation.")
    return Quaternion(q / norm).rotation_matrix


def transform_matrix(translation: "np.ndarray | list[float]", rotation_wxyz: "np.ndarray | list[float]", where: str = "pose") -> np.ndarray:
    """``target_from_source`` 4x4 from a nuScenes (translation, rotation) record.

    Args:
        translation: (3,) metres, the source origin in the target frame.
        rotation_wxyz: (4,) quaternion [w, x, y, z] rotating source axes into target axes.
        where: names the record in error messages.

    Returns:
        (4, 4) float64 homogeneous transform mapping source-frame points to the target frame.
    """
    t = np.asarray(translation, dtype=np.float64)
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise ValueError(f"{where}: expected a finite translation of 3 numbers, got {np.asarray(translation).tolist()}.")
    out = np.eye(4, dtype=np.float64)
    out[:3, :3] = quaternion_rotation(rotation_wxyz, where)
    out[:3, 3] = t
    return out


def _constant(values: np.ndarray) -> np.ndarray:
    values.setflags(write=False)
    return values


_EYE3 = _constant(np.eye(3))
_LAST_ROW = _constant(np.array([0.0, 0.0, 0.0, 1.0]))
_GRAM_TOLERANCE = _constant(1e-6 + 1e-5 * np.eye(3))  # np.allclose(gram, I, atol=1e-6)
_ROW_TOLERANCE = _constant(1e-8 + 1e-5 * _LAST_ROW)  # np.allclose(row, [0, 0, 0, 1])


def _check_transform(m: np.ndarray, name: str) -> None:
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise ValueError(f"{name}: expected a finite (4, 4) homogeneous transform, got shape {m.shape}.")


def invert_transform(target_from_source: np.ndarray) -> np.ndarray:
    """Exact inverse of a rigid 4x4 transform (``source_from_target``).

    Args:
        target_from_source: (4, 4) float64 rigid transform (orthonormal rotation).

    Returns:
        (4, 4) float64 ``source_from_target``.

    Raises:
        ValueError: not a finite (4, 4) matrix, or its rotation block is not orthonormal
            (the transpose would not be its inverse).
    """
    m = np.asarray(target_from_source, dtype=np.float64)
    _check_transform(m, "invert_transform")
    # np.allclose's bounds (atol + rtol * |expected|) written out: allclose costs ~40 us a call, and
    # prep composes two inverses per camera and frame.
    if not (np.abs(m[:3, :3] @ m[:3, :3].T - _EYE3) <= _GRAM_TOLERANCE).all() or not (np.abs(m[3] - _LAST_ROW) <= _ROW_TOLERANCE).all():
        raise ValueError("invert_transform: the matrix is not rigid (rotation not orthonormal or last row not [0, 0, 0, 1]).")
    rot_t = m[:3, :3].T
    out = np.eye(4, dtype=np.float64)
    out[:3, :3] = rot_t
    out[:3, 3] = -rot_t @ m[:3, 3]
    return out


def apply_transform(target_from_source: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map points from the source to the target frame.

    Args:
        target_from_source: (4, 4) float64.
        points: (N, 3) points in the source frame, metres (any float dtype).

    Returns:
        (N, 3) float64 points in the target frame.

    Raises:
        ValueError: the transform is not a finite (4, 4) matrix or the points are not (N, 3).
    """
    p = np.asarray(points, dtype=np.float64)
    m = np.asarray(target_from_source, dtype=np.float64)
    _check_transform(m, "apply_transform")
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"apply_transform: expected (N, 3) points, got shape {p.shape}; pass points[:, :3].")
    return p @ m[:3, :3].T + m[:3, 3]


def project_pinhole(points_cam: np.ndarray, intrinsics: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of camera-frame points.

    Args:
        points_cam: (N, 3) float64 camera frame (x right, y down, z forward), metres.
        intrinsics: (3, 3) float64 pinhole matrix K, pixels.

    Returns:
        uv: (N, 2) float64 pixel coordinates (u right, v down, pixel centres at integers);
            points with z == 0 give inf/nan (callers filter on depth first).
        depth: (N,) float64 camera-frame z, metres.

    Raises:
        ValueError: points not (N, 3) or intrinsics not (3, 3).
    """
    p = np.asarray(points_cam, dtype=np.float64)
    k = np.asarray(intrinsics, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"project_pinhole: expected (N, 3) camera-frame points, got shape {p.shape}.")
    if k.shape != (3, 3):
        raise ValueError(f"project_pinhole: expected a (3, 3) intrinsic matrix, got shape {k.shape}.")
    uvw = p @ k.T
    depth = p[:, 2].copy()
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = uvw[:, :2] / uvw[:, 2:3]
    return uv, depth
