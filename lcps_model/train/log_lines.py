"""Plain-text training log lines for cluster job logs (docs/training.md, Logs).

One line every ``log_every`` optimiser steps (when stderr is not a terminal, or without progress
bars) and one line per validation (always)::

    train step 20/200 epoch 0 lr 4.000e-03 | loss total 3.2140 sem_ce 1.2000 ... | data 0.010 s step 0.520 s | 3.85 frames/s | peak 1234 MiB | ETA 0:01:33
    val step 20 epoch 0 | PQ 12.34 PQ-dagger 13.00 mIoU 20.10 | best PQ 12.34 (step 20)

Data and step times are means per optimiser step over the window since the previous line, and
frames/s is the window's frames (all ranks) over its wall time, so one slow step does not set it.
"""

from __future__ import annotations

import resource
import time
from dataclasses import dataclass, field

import torch


def peak_memory_mib(device: torch.device) -> float:
    """Peak memory so far in MiB: ``torch.cuda.max_memory_allocated`` on CUDA (the allocator's
    peak), the process's maximum resident set size on the CPU (which has no allocator statistics)."""
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KiB


def format_duration(seconds: float) -> str:
    """``H:MM:SS`` (hours unbounded)."""
    s = max(int(round(seconds)), 0)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


@dataclass
class LogWindow:
    """Times and frames of the optimiser steps since the last train line.

    Attributes:
        started: ``time.perf_counter()`` at the window's start.
        steps: optimiser steps in the window.
        frames: frames trained in the window, all ranks.
        data_s: seconds spent waiting for batches.
        step_s: seconds spent in ``train_step``.
    """

    started: float = field(default_factory=time.perf_counter)
    steps: int = 0
    frames: int = 0
    data_s: float = 0.0
    step_s: float = 0.0

    def add(self, frames: int, data_s: float, step_s: float) -> None:
        self.steps += 1
        self.frames += frames
        self.data_s += data_s
        self.step_s += step_s

    def summary(self, now: float | None = None) -> dict[str, float]:
        """``{"data_s", "step_s"}`` (means per step, seconds), ``"frames_per_s"`` and ``"wall_s_per_step"``."""
        wall = max((time.perf_counter() if now is None else now) - self.started, 1e-9)
        n = max(self.steps, 1)
        return {"data_s": self.data_s / n, "step_s": self.step_s / n, "frames_per_s": self.frames / wall,
                "wall_s_per_step": wall / n}


def train_line(step: int, total: int, epoch: int, lr: float, loss: dict[str, float], window: dict[str, float],
               peak_mib: float, skipped_steps: int | None = None) -> str:
    """The train line (module docstring) from a :meth:`LogWindow.summary`; ``skipped_steps``: fp16
    steps the loss scaler skipped so far (shown when given)."""
    terms = " ".join(f"{name} {value:.4f}" for name, value in loss.items())
    eta = format_duration((total - step) * window["wall_s_per_step"])
    skipped = "" if skipped_steps is None else f" | fp16 skipped {skipped_steps}"
    return (f"train step {step}/{total} epoch {epoch} lr {lr:.3e} | loss {terms} | data {window['data_s']:.3f} s "
            f"step {window['step_s']:.3f} s | {window['frames_per_s']:.2f} frames/s | peak {peak_mib:.0f} MiB"
            f"{skipped} | ETA {eta}")


def val_line(step: int, epoch: int, pq: float, pq_dagger: float, miou: float, best_pq: float,
             best_step: int) -> str:
    """The validation line (module docstring); metrics as fractions, printed in percent."""
    return (f"val step {step} epoch {epoch} | PQ {100 * pq:.2f} PQ-dagger {100 * pq_dagger:.2f} mIoU {100 * miou:.2f} | "
            f"best PQ {100 * best_pq:.2f} (step {best_step})")
