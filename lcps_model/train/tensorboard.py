"""Optional TensorBoard event files of a training run, written from the metrics.jsonl records.

``metrics.jsonl`` stays the source of truth: every scalar written here is a number of a jsonl record,
at the record's ``step``, under a tag derived from its key (``scalars_of_record``). The writer is
``torch.utils.tensorboard.SummaryWriter``, which needs the ``tensorboard`` package (the
``tensorboard`` extra); view with ``tensorboard --logdir RUN/tensorboard``.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from schemas.extras import require

PURPOSE = "lcps-train --tensorboard"
_VAL_KEYS = ("PQ", "PQ_dagger", "SQ", "RQ", "PQ_th", "SQ_th", "RQ_th", "PQ_st", "SQ_st", "RQ_st", "mIoU")


def require_tensorboard() -> None:
    """Raise MissingExtraError (naming the ``tensorboard`` extra) unless event files can be written."""
    require("tensorboard", "tensorboard", "tensorboard", PURPOSE)
    require("torch.utils.tensorboard", "tensorboard", "tensorboard", PURPOSE)


def scalars_of_record(record: dict[str, Any]) -> dict[str, float]:
    """The TensorBoard scalars of one metrics.jsonl record.

    Args:
        record: a ``{"kind": "train" | "val", "step", ...}`` line of metrics.jsonl.

    Returns:
        tag -> value. train: ``train/loss/<term>`` for every loss term (``total`` included),
        ``train/lr``, ``train/frames_per_s``. val: ``val/<PQ|PQ_dagger|SQ|RQ|..._th|..._st|mIoU>``
        (fractions, as in the jsonl) and ``val_class_<PQ|SQ|RQ|IoU>/<class name>`` per class.
        Non-finite values are kept (TensorBoard shows NaN); unknown kinds give no scalars.
    """
    out: dict[str, float] = {}
    if record.get("kind") == "train":
        for term, value in record.get("loss", {}).items():
            out[f"train/loss/{term}"] = float(value)
        for key in ("lr", "frames_per_s"):
            if key in record:
                out[f"train/{key}"] = float(record[key])
    elif record.get("kind") == "val":
        for key in _VAL_KEYS:
            if key in record:
                out[f"val/{key}"] = float(record[key])
        for name, values in record.get("per_class", {}).items():
            for metric, value in values.items():
                out[f"val_class_{metric}/{name}"] = float(value)
    return out


class TensorBoardLog:
    """Event files under ``log_dir``, opened on the first record (so a refused run leaves nothing).

    Args:
        log_dir: folder for the event files (``RUN/tensorboard``); a resumed run adds a new file there.
    """

    def __init__(self, log_dir: str | os.PathLike) -> None:
        require_tensorboard()
        self.log_dir = Path(log_dir)
        self._writer = None

    def add(self, record: dict[str, Any]) -> None:
        """Write the scalars of one metrics.jsonl record at its step (validation records are flushed at once)."""
        if self._writer is None:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(log_dir=str(self.log_dir))
        step = int(record["step"])
        for tag, value in scalars_of_record(record).items():
            self._writer.add_scalar(tag, value if math.isfinite(value) else float("nan"), global_step=step)
        if record.get("kind") == "val":
            self._writer.flush()

    def close(self) -> None:
        """Flush and close the event file (safe to call twice)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None


__all__ = ["PURPOSE", "TensorBoardLog", "require_tensorboard", "scalars_of_record"]
