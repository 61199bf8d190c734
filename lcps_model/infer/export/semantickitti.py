"""SemanticKITTI prediction folders and label files (docs/design.md, SemanticKITTI on disk and Benchmark outputs; fixes official defect 9, Export fills and maps).

Layout: ``out/sequences/XX/predictions/NNNNNN.label``, one little-endian uint32 per point of the scan,
``raw_semantic_id | instance << 16`` where the raw id is the train id sent through the manifest's
``inverse_map`` (train id 1 -> raw 10 "car", ...). The evaluation side reads the same files back
and maps raw ids to train ids with the ``learning_map``, as the semantic-kitti-api does.

Segments are keyed as the official ``evaluate_panoptic.py`` keys them ("ensure that instance ids
are really unique"): the instance id of a point is its **whole uint32 label**, so a segment is
(train class, raw semantic id, instance bits). Road (raw 40) and lane-marking (raw 60) points are
two segments of class road even with equal instance bits, and so are a car (10) and a moving car
(252) that share instance bits.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from schemas.atomic import write_bytes_atomic

_UNMAPPED = -1
_RAW_IDS = 1 << 16


def split_token(token: str) -> tuple[str, str]:
    """``'SS_NNNNNN'`` -> (sequence "SS", scan "NNNNNN").

    Raises:
        ValueError: not a SemanticKITTI frame token.
    """
    seq, sep, scan = str(token).rpartition("_")
    if not sep or not (len(seq) == 2 and seq.isdigit() and len(scan) == 6 and scan.isdigit()):
        raise ValueError(f"{token!r} is not a SemanticKITTI frame token 'SS_NNNNNN'; were these shards "
                         f"written by `lcps-prep semantickitti`?")
    return seq, scan


def inverse_lut(classes: dict[str, Any]) -> np.ndarray:
    """(M,) uint32 raw semantic id of every train id, from the manifest's ``inverse_map``.

    Raises:
        ValueError: the class block has no inverse map, or it misses a train id.
    """
    inverse = classes.get("inverse_map")
    names = classes.get("names", [])
    if not inverse:
        raise ValueError(f"manifest classes (label_source {classes.get('label_source')!r}) have no 'inverse_map'; "
                         f"SemanticKITTI export needs shards written by `lcps-prep semantickitti`.")
    missing = [i for i in range(len(names)) if str(i) not in inverse]
    if missing:
        raise ValueError(f"manifest inverse_map lacks train ids {missing}; re-run `lcps-prep semantickitti`.")
    return np.asarray([int(inverse[str(i)]) for i in range(len(names))], dtype=np.uint32)


def learning_lut(classes: dict[str, Any]) -> np.ndarray:
    """(65536,) int64 train id of every raw semantic id; -1 for ids the learning map does not list."""
    lut = np.full(_RAW_IDS, _UNMAPPED, dtype=np.int64)
    for raw, train in classes["learning_map"].items():
        lut[int(raw)] = int(train)
    return lut


def kitti_label_values(panoptic_class: np.ndarray, instance: np.ndarray, inverse: np.ndarray, where: str = "") -> np.ndarray:
    """``.label`` content of one frame.

    Args:
        panoptic_class: (N,) integer train id per point after post-processing (0 = void / unlabeled).
        instance: (N,) integer instance id, 0..65535 (0 for stuff and void).
        inverse: ``inverse_lut(classes)``.
        where: names the frame in errors.

    Returns:
        (N,) uint32 ``inverse[class] | instance << 16``.
    """
    cls = np.asarray(panoptic_class).astype(np.int64)
    inst = np.asarray(instance).astype(np.int64)
    if cls.shape != inst.shape or cls.ndim != 1:
        raise ValueError(f"{where}: class {cls.shape} and instance {inst.shape} must be equal (N,) arrays.")
    if cls.size and (cls.min() < 0 or cls.max() >= inverse.shape[0]):
        raise ValueError(f"{where}: train ids outside 0..{inverse.shape[0] - 1}.")
    if inst.size and (inst.min() < 0 or inst.max() >= _RAW_IDS):
        raise ValueError(f"{where}: instance ids span {inst.min()}..{inst.max()}; .label files hold 0..65535.")
    return inverse[cls] | (inst.astype(np.uint32) << np.uint32(16))


def read_kitti_label_file(path: str | os.PathLike, num_points: int) -> np.ndarray:
    """Read one ``.label`` file (prediction or ground truth) of a scan with ``num_points`` points.

    Returns:
        (N,) uint32.

    Raises:
        FileNotFoundError: missing file.
        ValueError: a size other than 4 * N bytes (the message says when the size fits another dtype).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: label file missing; every scan needs one NNNNNN.label "
                                f"(one uint32 per point: semantic | instance << 16).")
    size = path.stat().st_size
    if size != 4 * num_points:
        hint = ""
        for dtype, width in (("uint8", 1), ("uint16 / int16", 2), ("int64 / uint64 / float64", 8)):
            if size == width * num_points:
                hint = f" The size fits {num_points} values of {dtype}: write np.uint32 (value.astype(np.uint32).tofile)."
        raise ValueError(f"{path}: {size} bytes, expected {4 * num_points} (uint32 for each of the scan's "
                         f"{num_points} points).{hint}")
    return np.fromfile(path, dtype="<u4").astype(np.uint32, copy=False)


def kitti_eval_labels(label: np.ndarray, lut: np.ndarray, where: str = "") -> tuple[np.ndarray, np.ndarray]:
    """Evaluation labels of a ``.label`` array, as the semantic-kitti-api reads them.

    Args:
        label: (N,) uint32 ``raw | instance << 16``.
        lut: ``learning_lut(classes)``.
        where: names the file in errors.

    Returns:
        (train id (N,) int64, instance key (N,) int64 = the whole uint32 label, as the official
        evaluator uses it: raw semantic id and instance bits together).

    Raises:
        ValueError: a raw semantic id the learning map does not list (e.g. train ids written
            without the inverse map).
    """
    raw = np.asarray(label).astype(np.int64)
    sem = lut[raw & 0xFFFF]
    if (sem == _UNMAPPED).any():
        bad = np.unique(raw[sem == _UNMAPPED] & 0xFFFF)[:8].tolist()
        raise ValueError(f"{where}: raw semantic ids {bad} are not SemanticKITTI labels (learning_map); predictions "
                         f"must hold raw ids (train id -> inverse_map), e.g. 10 for car, not 1.")
    return sem, raw


class KittiSubmission:
    """Writes ``out/sequences/XX/predictions/NNNNNN.label`` files.

    Args:
        out: prediction root.
        classes: the manifest's class block (its ``inverse_map``).
    """

    def __init__(self, out: str | os.PathLike, classes: dict[str, Any]) -> None:
        self.out = Path(out)
        self.inverse = inverse_lut(classes)
        self.frames = 0

    def path(self, token: str) -> Path:
        """Where the file of frame ``token`` ('SS_NNNNNN') goes."""
        seq, scan = split_token(token)
        return self.out / "sequences" / seq / "predictions" / f"{scan}.label"

    def write(self, token: str, panoptic_class: np.ndarray, instance: np.ndarray) -> Path:
        """Write one frame; arrays as in ``kitti_label_values``."""
        path = self.path(token)
        write_bytes_atomic(path, kitti_label_values(panoptic_class, instance, self.inverse, where=token).astype("<u4").tobytes())
        self.frames += 1
        return path


__all__ = ["KittiSubmission", "inverse_lut", "kitti_eval_labels", "kitti_label_values", "learning_lut",
           "read_kitti_label_file", "split_token"]
