"""Prediction folders that look valid are valid: stage everything, then commit at the end.

``lcps-predict`` writes every file into ``OUT/.lcps-predict-<pid>.tmp/`` (same layout as the final
output). Only when every frame is written are the produced folders moved into place, the marker
file (nuScenes ``<eval_set>/submission.json``, SemanticKITTI ``lcps_predict.json``) last, after the
old marker was removed first. A run killed before or during the commit therefore leaves either the
previous complete output or a folder without its marker, which ``lcps-eval`` refuses; never a mix
of two models under a valid-looking marker.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path
from typing import Iterable, Sequence

from schemas.atomic import process_alive

STAGING_PREFIX = ".lcps-predict-"
IDENTITY_NAME = "lcps_predict.json"
"""Frame list and model identity of a prediction folder (beside nuScenes submission.json / at the KITTI root)."""

_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


def check_eval_set_name(name: str) -> str:
    """An eval-set folder name: letters, digits, '_', '-', '.'; no path separators, no '..'.

    Raises:
        ValueError: anything else (it would write outside ``--out``).
    """
    if not isinstance(name, str) or not _SAFE_NAME.match(name) or ".." in name:
        raise ValueError(f"--eval-set {name!r}: an eval-set name is one folder name (letters, digits, '_', '-', '.'), "
                         f"e.g. val, test, mini_val; path separators and '..' are refused.")
    return name


def staging_dir(out: Path) -> Path:
    """``OUT/.lcps-predict-<pid>.tmp`` (created empty; stale ones of dead processes removed first)."""
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob(f"{STAGING_PREFIX}*.tmp"):
        pid = old.name[len(STAGING_PREFIX):-len(".tmp")]
        if pid.isdigit() and not process_alive(int(pid)):
            shutil.rmtree(old, ignore_errors=True)
    stage = out / f"{STAGING_PREFIX}{os.getpid()}.tmp"
    if stage.exists():
        shutil.rmtree(stage)
    stage.mkdir()
    return stage


def commit(stage: Path, out: Path, parts: Sequence[str], marker: str, remove: Iterable[str] = ()) -> None:
    """Move ``stage/<part>`` over ``out/<part>`` for every part, then ``stage/<marker>`` last.

    Args:
        stage: the staging folder (removed at the end).
        out: the output root.
        parts: relative folders (or files) to replace, e.g. "panoptic/val"; the caller has checked that
            whatever is there is an earlier lcps-predict output (``ownership.check_prediction_out``).
        marker: relative path of the file that makes the output valid, e.g. "val/submission.json".
        remove: files of the earlier output being replaced (relative paths) that no new part covers:
            deleted before the marker goes in, so no file of the old run stays beside the new one.
    """
    (out / marker).unlink(missing_ok=True)  # first: while parts are swapped, the old output is not valid-looking
    covered = [*parts, marker]
    for rel in sorted(remove):
        if any(rel == p or rel.startswith(f"{p}/") for p in covered):
            continue
        path = out / rel
        path.unlink(missing_ok=True)
        for parent in path.parents:  # folders the old output leaves empty
            if parent == out or not parent.is_dir() or any(parent.iterdir()):
                break
            parent.rmdir()
    for rel in [*parts, marker]:
        src, dst = stage / rel, out / rel
        if not src.exists():
            continue
        dst.parent.mkdir(parents=True, exist_ok=True)
        old = dst.with_name(f".{dst.name}.old-{os.getpid()}")
        if dst.exists():
            os.replace(dst, old)
        os.replace(src, dst)
        if old.is_dir():
            shutil.rmtree(old)
        elif old.exists():
            old.unlink()
    shutil.rmtree(stage, ignore_errors=True)


__all__ = ["IDENTITY_NAME", "STAGING_PREFIX", "check_eval_set_name", "commit", "staging_dir"]
