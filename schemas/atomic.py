"""Atomic file writes shared by every stage: a reader sees the old file or the whole new one, never a part.

Data goes to a temporary name beside the target (``.<name>.tmp-<pid>``, ignored by the readers),
is fsynced and renamed over the target. On any failure the temporary file is removed; a full disk
raises ``OSError(ENOSPC)`` whose ``filename`` is the target and whose ``lcps_needed`` attribute is
the number of bytes the write needed, so the CLIs can print one line naming both.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path


def temporary_name(path: Path) -> Path:
    """Where ``write_bytes_atomic`` stages ``path``."""
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def _fsync(fd: int) -> None:
    os.fsync(fd)


def write_bytes_atomic(path: str | os.PathLike, data: bytes | bytearray | memoryview) -> Path:
    """Write ``data`` to ``path`` atomically (parent folders created).

    Raises:
        OSError: the write failed (ENOSPC: ``filename`` = ``path``, ``lcps_needed`` = len(data));
            no temporary file is left behind and an existing ``path`` is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_name(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            _fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        if exc.errno == errno.ENOSPC:
            err = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
            err.lcps_needed = len(data)
            raise err from None
        raise
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """``write_bytes_atomic`` of UTF-8 text."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def remove_stale_temporaries(folder: str | os.PathLike) -> int:
    """Delete ``.<name>.tmp-<pid>`` files under ``folder`` left by processes that no longer run.

    Returns:
        How many were removed.
    """
    removed = 0
    for tmp in Path(folder).rglob(".*.tmp-*"):
        pid = tmp.name.rsplit("-", 1)[-1]
        if pid.isdigit() and int(pid) != os.getpid() and not process_alive(int(pid)) and tmp.is_file():
            tmp.unlink(missing_ok=True)
            removed += 1
    return removed


def process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


__all__ = ["process_alive", "remove_stale_temporaries", "temporary_name", "write_bytes_atomic", "write_text_atomic"]
