"""Run-folder safety: a fresh run never mixes with an old one, a resumed run's log has each step once.

Files of a run folder: ``config.json``, ``metrics.jsonl``, ``last.pt``, ``best.pt``.
"""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path
from typing import Any

from schemas.atomic import write_text_atomic

RUN_FILES = ("config.json", "metrics.jsonl", "last.pt", "best.pt")


def prepare_fresh_run(run_dir: Path, overwrite: bool) -> None:
    """Create ``run_dir`` for a new run.

    Raises:
        FileExistsError: it holds files of an earlier run and ``overwrite`` is False (names them).
    """
    run_dir.mkdir(parents=True, exist_ok=True)
    present = [name for name in RUN_FILES if (run_dir / name).exists()]
    if present and not overwrite:
        raise FileExistsError(f"{run_dir}: already holds a run ({', '.join(present)}); pass --resume to continue it, "
                              f"--overwrite to replace it, or choose another --out folder.")
    for name in present:
        (run_dir / name).unlink()


def read_config_file(path: Path) -> dict[str, Any]:
    """A JSON config file (a run folder's ``config.json`` or a ``TrainConfig`` JSON) as a dict.

    Raises:
        FileNotFoundError: no such file. ValueError: not valid JSON, or not a JSON object (names the file).
    """
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such config file (pass a run folder's config.json).")
    try:
        data = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not valid JSON ({exc}); the config is damaged.") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object (a run folder's config.json), got {type(data).__name__}.")
    return data


def read_run_config(run_dir: Path) -> dict[str, Any]:
    """``run_dir/config.json`` as a dict.

    Raises:
        FileNotFoundError: no config. ValueError: not valid JSON / not a run config (names the file).
    """
    path = run_dir / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no run config; is {run_dir} a run folder written by lcps-train?")
    data = read_config_file(path)
    if not isinstance(data.get("train"), dict):
        raise ValueError(f"{path}: not an lcps-train run config (no 'train' block).")
    return data


def check_resume_shards(run_dir: Path, train_folder: Path) -> None:
    """Refuse to resume a run on other training shards than it started with (names both folders)."""
    saved = read_run_config(run_dir).get("train_shards")
    if saved is not None and Path(saved).resolve() != Path(train_folder).resolve():
        raise ValueError(f"{run_dir}: the run was trained on {saved}, not {train_folder}; resume with the same "
                         f"shard folder, or start a new run (another --out).")


def truncate_metrics(path: Path, step: int) -> int:
    """Keep the records of ``metrics.jsonl`` up to ``step`` (the resumed checkpoint's): the steps after it
    are trained again and logged again. A partly written last line (killed run) is dropped too.

    Returns:
        How many lines were removed.
    """
    if not path.is_file():
        return 0
    keep, dropped = [], 0
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
            ok = isinstance(record, dict) and int(record.get("step", 0)) <= step
        except (json.JSONDecodeError, TypeError, ValueError):
            ok = False
        if ok:
            keep.append(line)
        else:
            dropped += 1
    if dropped:
        write_text_atomic(path, "".join(f"{line}\n" for line in keep))
    return dropped


def append_metrics(path: Path, record: dict[str, Any]) -> None:
    """Append one JSON line; on a failed write the file is cut back to its old size (no partial line).

    Raises:
        OSError: the write failed (ENOSPC names ``path``).
    """
    line = json.dumps(record, sort_keys=True) + "\n"
    size = path.stat().st_size if path.exists() else 0
    try:
        with open(path, "a") as f:
            f.write(line)
            f.flush()
    except OSError as exc:
        with open(path, "r+b") as f:
            f.truncate(size)
        if exc.errno == errno.ENOSPC:
            err = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
            err.lcps_needed = len(line)
            raise err from None
        raise


__all__ = ["RUN_FILES", "append_metrics", "check_resume_shards", "prepare_fresh_run", "read_config_file", "read_run_config",
           "truncate_metrics"]
