"""SemanticKITTI ``calib.txt``: the rectified projections P0..P3 and the velodyne -> cam0 transform Tr.

KITTI odometry stores, per sequence, ``P_j`` (3x4, rectified camera j, pixels) and ``Tr`` (3x4,
``cam0_from_velo``), and a point projects as ``pixel ~ P_j @ [Tr; 0 0 0 1] @ [x y z 1]^T``. Every
``P_j`` of a sequence shares the left 3x3 ``K`` and differs only in its last column
``K @ t_j`` (the stereo baseline), so ``P_j = K [I | t_j]`` and the projection splits into a pinhole
``K`` and a rigid ``camj_from_velo = [I t_j; 0 1] @ Tr4``: the form the ACPA code consumes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lcps_prep.errors import PrepError

PROJECTIONS = ("P0", "P1", "P2", "P3")
TR_KEYS = ("Tr", "Tr_velo_to_cam")
"""Accepted names of the velodyne -> cam0 line (odometry calib.txt uses ``Tr``)."""

CAMERA_PROJECTION = {"image_0": "P0", "image_1": "P1", "image_2": "P2", "image_3": "P3"}
"""Camera folder -> its projection line (image_2 / image_3 are the left / right colour cameras)."""

ROTATION_TOLERANCE = 1e-4
"""max |R R^T - I| accepted for Tr's rotation (KITTI's is orthonormal to about 1e-7)."""


@dataclass(frozen=True)
class KittiCalib:
    """One sequence's calibration.

    Attributes:
        path: the calib.txt it came from.
        projections: "P0".."P3" -> (3, 4) float64 rectified projection, original-image pixels.
        cam0_from_velo: (4, 4) float64 rigid transform, velodyne frame -> rectified cam0 frame, metres.
    """

    path: Path
    projections: dict[str, np.ndarray]
    cam0_from_velo: np.ndarray

    def intrinsics(self, camera: str) -> np.ndarray:
        """(3, 3) float64 K of a camera folder ("image_2"): the left 3x3 of its P, original pixels."""
        return self._projection(camera)[:, :3].copy()

    def cam_from_velo(self, camera: str) -> np.ndarray:
        """(4, 4) float64 velodyne -> rectified camera frame of a camera folder, metres.

        ``K @ (cam_from_velo @ p)[:3]`` equals ``P_j @ [Tr; 0 0 0 1] @ p`` for every homogeneous p,
        and its third component is the camera-frame depth.
        """
        p = self._projection(camera)
        cam_from_cam0 = np.eye(4)
        cam_from_cam0[:3, 3] = np.linalg.solve(p[:, :3], p[:, 3])  # t_j = K^-1 P_j[:, 3]
        return cam_from_cam0 @ self.cam0_from_velo

    def _projection(self, camera: str) -> np.ndarray:
        if camera not in CAMERA_PROJECTION:
            raise PrepError(f"unknown KITTI camera {camera!r}; expected one of {sorted(CAMERA_PROJECTION)}.")
        return self.projections[CAMERA_PROJECTION[camera]]


def _matrix(values: list[str], path: Path, lineno: int, key: str) -> np.ndarray:
    try:
        numbers = np.array([float(v) for v in values], dtype=np.float64)
    except ValueError:
        bad = next(v for v in values if not _is_float(v))
        raise PrepError(
            f"{path}:{lineno}: {key} has the non-numeric value {bad!r}; expected 12 numbers (a 3x4 row-major matrix)."
        ) from None
    if numbers.size != 12:
        raise PrepError(f"{path}:{lineno}: {key} has {numbers.size} numbers, expected 12 (a 3x4 row-major matrix).")
    if not np.all(np.isfinite(numbers)):
        raise PrepError(f"{path}:{lineno}: {key} has non-finite values {numbers.tolist()}; repair the calibration file.")
    return numbers.reshape(3, 4)


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _check_projection(p: np.ndarray, path: Path, lineno: int, key: str) -> None:
    k = p[:, :3]
    # A rectified projection has K's last row (0, 0, 1); then P's third output is the camera depth.
    if not np.allclose(k[2], (0.0, 0.0, 1.0), atol=1e-9) or abs(k[0, 0]) < 1e-9 or abs(k[1, 1]) < 1e-9:
        raise PrepError(
            f"{path}:{lineno}: {key} = {p.tolist()} is not a rectified projection K [I | t] "
            f"(expected K's last row 0 0 1 and non-zero focal lengths); this is not a KITTI odometry calib.txt."
        )


def _check_rigid(m: np.ndarray, path: Path, lineno: int, key: str) -> None:
    r = m[:3, :3]
    err = float(np.abs(r @ r.T - np.eye(3)).max())
    if err > ROTATION_TOLERANCE or np.linalg.det(r) <= 0:
        raise PrepError(
            f"{path}:{lineno}: {key}'s 3x3 part is not a rotation (max |R R^T - I| = {err:.2g}, det = {np.linalg.det(r):.4g}); "
            f"expected the rigid velodyne -> cam0 transform. Repair the calibration file."
        )


def read_calib(path: str | Path) -> KittiCalib:
    """Parse a KITTI odometry ``calib.txt``.

    Lines are ``KEY: v1 ... v12`` (3x4 row-major); blank lines and unknown keys (e.g. the raw
    dataset's ``R0_rect``) are ignored. P0..P3 and Tr (or ``Tr_velo_to_cam``) are required.

    Args:
        path: the file.

    Returns:
        KittiCalib with float64 matrices.

    Raises:
        PrepError: missing file, a line without ``KEY:``, a required key missing or repeated, a value
            that is not a number, not 12 numbers, a P that is not rectified, or a Tr that is not rigid;
            the message names the file and line.
    """
    path = Path(path)
    if not path.is_file():
        raise PrepError(
            f"{path}: calibration file not found; every sequence folder needs the calib.txt of the KITTI odometry calibration archive."
        )
    found: dict[str, tuple[np.ndarray, int]] = {}
    for lineno, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        key = key.strip()
        if not sep or not key or " " in key:
            raise PrepError(f"{path}:{lineno}: expected 'KEY: 12 numbers', got {line.strip()[:60]!r}; this is not a KITTI calib.txt.")
        if key not in PROJECTIONS and key not in TR_KEYS:
            continue
        if key in found:
            raise PrepError(f"{path}:{lineno}: {key} appears again (first on line {found[key][1]}); keep one line per matrix.")
        found[key] = (_matrix(rest.split(), path, lineno, key), lineno)
    missing = [k for k in PROJECTIONS if k not in found]
    tr_keys = [k for k in TR_KEYS if k in found]
    if not tr_keys:
        missing.append("Tr")
    if missing:
        raise PrepError(f"{path}: lacks {missing}; a KITTI odometry calib.txt has lines P0, P1, P2, P3 and Tr.")
    if len(tr_keys) > 1:
        (a, line_a), (b, line_b) = [(k, found[k][1]) for k in tr_keys]
        raise PrepError(f"{path}: has both {a} (line {line_a}) and {b} (line {line_b}); keep one.")
    for key in PROJECTIONS:
        _check_projection(found[key][0], path, found[key][1], key)
    tr, tr_line = found[tr_keys[0]]
    cam0_from_velo = np.eye(4)
    cam0_from_velo[:3] = tr
    _check_rigid(cam0_from_velo, path, tr_line, tr_keys[0])
    return KittiCalib(path=path, projections={k: found[k][0] for k in PROJECTIONS}, cam0_from_velo=cam0_from_velo)


__all__ = ["PROJECTIONS", "TR_KEYS", "CAMERA_PROJECTION", "KittiCalib", "read_calib"]
