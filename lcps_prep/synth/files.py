"""Deterministic binary writers (same bytes for the same arrays)."""

from __future__ import annotations

import io
import json
import shutil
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


def prepare_output(out_root: Path, marker: str, generator: str, overwrite: bool, owned) -> None:
    """Make ``out_root`` ready for a generator: create it, or replace that generator's previous output.

    Args:
        out_root: the output folder.
        marker: file name the generator writes into every output it makes.
        generator: its name, for the error messages.
        overwrite: replace a previous output of this generator.
        owned: callable ``owned(previous_marker_json) -> iterable of names`` under out_root that a
            previous output consists of (removed before regenerating).

    Raises:
        NotADirectoryError: out_root is a file.
        FileExistsError: out_root is not empty and not this generator's output, or is one and
            overwrite is False.
    """
    if out_root.exists() and not out_root.is_dir():
        raise NotADirectoryError(f"Output {out_root} exists and is not a folder; pass a folder path.")
    if not out_root.exists() or not any(out_root.iterdir()):
        out_root.mkdir(parents=True, exist_ok=True)
        return
    marker_path = out_root / marker
    if not marker_path.is_file():
        raise FileExistsError(
            f"Output folder {out_root} is not empty and is not a {generator} output (no {marker}); "
            f"refusing to write into it. Choose a new or empty folder.")
    if not overwrite:
        raise FileExistsError(
            f"Output folder {out_root} holds a previous generated dataset; "
            f"pass overwrite=True (`lcps-prep synth --overwrite`) to replace it.")
    for name in owned(json.loads(marker_path.read_text())):
        target = out_root / name
        if target.is_dir():
            shutil.rmtree(target)
        elif target.exists():
            target.unlink()
