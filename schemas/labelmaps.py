"""Per-camera label images: the challenge class of the nearest LiDAR point at every projected pixel."""

from __future__ import annotations

from typing import Any

import numpy as np

from schemas.reader import FrameData

NO_POINT = 255
"""Label-map value of a stored-image pixel that no point lands on."""


def point_classes(frame: FrameData, classes: dict[str, Any]) -> np.ndarray:
    """Training class of every point of a frame, from the manifest's class block.

    Args:
        frame: a frame from ShardReader.frame.
        classes: ``Manifest.classes`` (nuScenes: general_to_challenge; SemanticKITTI: learning_map).

    Returns:
        (N,) uint8 class per point (nuScenes challenge class 0..16, 0 = ignore).

    Raises:
        ValueError: the frame has no labels, or the class block has no known mapping.
    """
    cols = frame.points.column_names
    if "general_to_challenge" in classes:
        labels = frame.points.column("lidarseg")
        if labels.null_count:
            raise ValueError(f"frame {frame.lidar_token}: points have no lidarseg labels (null); label maps need a labelled split.")
        lut = np.asarray(classes["general_to_challenge"], dtype=np.uint8)
        return lut[labels.to_numpy().astype(np.intp)]
    if "learning_map" in classes and "raw_label" in cols:
        labels = frame.points.column("raw_label")
        if labels.null_count:
            raise ValueError(f"frame {frame.lidar_token}: points have no raw_label values (null); label maps need a labelled split.")
        semantic = labels.to_numpy().astype(np.int64) & 0xFFFF
        lut = np.zeros(1 << 16, dtype=np.uint8)
        for raw, train in classes["learning_map"].items():
            lut[int(raw)] = train
        return lut[semantic]
    raise ValueError(f"manifest classes (label_source {classes.get('label_source')!r}) give no point-label mapping.")


def label_maps(frame: FrameData, classes: dict[str, Any]) -> dict[str, np.ndarray]:
    """Per camera, the class of the nearest point projected onto each stored-image pixel.

    Built from the alignment joined to the points (``alignment.point_index`` -> points row) at the
    stored pixel (``row``, ``col``); where several points land on one pixel the one with the
    smallest depth wins (ties: the lower point index).

    Args:
        frame: a frame from ShardReader.frame.
        classes: ``Manifest.classes``.

    Returns:
        camera name -> (h_s, w_s) uint8 class map (stored image size), NO_POINT (255) where no point lands.
    """
    cls = point_classes(frame, classes)
    al = frame.alignment
    cam = np.asarray(al.column("camera").to_pylist(), dtype=object)
    point = al.column("point_index").to_numpy()
    row = al.column("row").to_numpy().astype(np.int64)
    col = al.column("col").to_numpy().astype(np.int64)
    depth = al.column("depth").to_numpy()
    out = {}
    for name, h_s, w_s in zip(
        frame.cameras.column("camera").to_pylist(),
        frame.cameras.column("image_height").to_pylist(),
        frame.cameras.column("image_width").to_pylist(),
    ):
        sel = np.flatnonzero(cam == name)
        pixel = row[sel] * w_s + col[sel]
        order = np.lexsort((point[sel], depth[sel], pixel))  # by pixel, then nearest, then lowest index
        first = order[np.unique(pixel[order], return_index=True)[1]]
        image = np.full(h_s * w_s, NO_POINT, dtype=np.uint8)
        image[pixel[first]] = cls[point[sel][first]]
        out[name] = image.reshape(h_s, w_s)
    return out


__all__ = ["NO_POINT", "point_classes", "label_maps"]
