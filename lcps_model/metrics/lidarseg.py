"""nuScenes lidarseg mIoU, equal to the devkit's ``LidarSegEval`` (``nuscenes.eval.lidarseg``).

The conventions it reproduces:

- one confusion matrix (rows: ground truth, columns: prediction) over every point of every frame;
  the ignore class's row and column are zeroed, so points whose ground truth is ignore do not count
  and predictions must lie in 1..num_classes-1 (the devkit asserts it; here a ValueError);
- IoU_c = TP / (TP + FP + FN); a class with an empty union is NaN and left out of the mean;
- mIoU = nanmean of IoU over classes 1..num_classes-1.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


class LidarsegEvaluator:
    """Streams (prediction, ground truth) class arrays of frames into one confusion matrix.

    Args:
        class_names: names indexed by class id, the ignore class included (17 for nuScenes).
        ignore_index: the ignore class (0).
    """

    def __init__(self, class_names: Sequence[str], ignore_index: int = 0) -> None:
        self.names = [str(n) for n in class_names]
        self.num_classes = len(self.names)
        self.ignore = int(ignore_index)
        self.conf = np.zeros((self.num_classes, self.num_classes), dtype=np.int64)
        self.frames = 0

    def update(self, pred: np.ndarray, gt: np.ndarray, where: str = "") -> None:
        """Add one frame: ``pred`` and ``gt`` (N,) integer class ids (challenge classes).

        Raises:
            ValueError: lengths differ, gt outside 0..C-1, or a prediction outside 1..C-1 (names ``where``).
        """
        pred = np.asarray(pred).astype(np.int64)
        gt = np.asarray(gt).astype(np.int64)
        c = self.num_classes
        if pred.shape != gt.shape or pred.ndim != 1:
            raise ValueError(f"{where}: prediction {pred.shape} and ground truth {gt.shape} must be equal (N,) arrays.")
        if gt.size and (gt.min() < 0 or gt.max() >= c):
            raise ValueError(f"{where}: ground-truth classes outside 0..{c - 1}.")
        bad = (pred < 0) | (pred >= c) | (pred == self.ignore)
        if bad.any():
            raise ValueError(f"{where}: {int(bad.sum())} point(s) predicted as {np.unique(pred[bad])[:5].tolist()}; "
                             f"lidarseg predictions must be classes 1..{c - 1} (never the ignore class).")
        cm = np.bincount(gt * c + pred, minlength=c * c).reshape(c, c)
        cm[self.ignore, :] = 0
        cm[:, self.ignore] = 0
        self.conf += cm
        self.frames += 1

    def per_class_iou(self) -> np.ndarray:
        """(C,) float64 IoU per class id; NaN where the union is empty (the ignore class always)."""
        inter = np.diag(self.conf).astype(np.float64)
        union = self.conf.sum(axis=0) + self.conf.sum(axis=1) - np.diag(self.conf)
        with np.errstate(divide="ignore", invalid="ignore"):
            return inter / union.astype(np.float64)

    def compute(self) -> dict:
        """``{"mIoU": float, "per_class": {name: IoU or None}, "frames": int}`` (classes but ignore).

        Raises:
            ValueError: no frame was added.
        """
        if not self.frames:
            raise ValueError("LidarsegEvaluator.compute() before any update(); add at least one frame.")
        iou = self.per_class_iou()
        keep = [k for k in range(self.num_classes) if k != self.ignore]
        valid = [float(iou[k]) for k in keep if not np.isnan(iou[k])]
        return {"mIoU": float(np.mean(valid)) if valid else float("nan"),
                "per_class": {self.names[k]: (None if np.isnan(iou[k]) else float(iou[k])) for k in keep},
                "frames": self.frames}


def format_lidarseg(result: dict) -> str:
    """Printable per-class IoU table of ``LidarsegEvaluator.compute()``."""
    width = max(len(n) for n in result["per_class"])
    lines = [f"{'class':<{width}}  {'IoU':>6}", "-" * (width + 8)]
    lines += [f"{name:<{width}}  {'-':>6}" if v is None else f"{name:<{width}}  {100 * v:6.2f}"
              for name, v in result["per_class"].items()]
    lines.append(f"lidarseg mIoU {100 * result['mIoU']:.2f} ({result['frames']} frames)")
    return "\n".join(lines)


__all__ = ["LidarsegEvaluator", "format_lidarseg"]
