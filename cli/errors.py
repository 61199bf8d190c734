"""One-line errors for every CLI: a failure is a message on stderr and exit status 1, never a traceback.

Each command body runs inside ``user_errors("lcps-xxx")``. Known failures are written so that their
message names the file or value (the libraries raise them that way); a full disk becomes one line
naming the path and the free space left. Anything else is still one line (type and message) so a
user never sees a traceback; set ``LCPS_DEBUG=1`` to get the traceback instead.
"""

from __future__ import annotations

import errno
import os
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import typer


def _free_space(path: str | None) -> str:
    """Free bytes on the file system of ``path`` (or of its nearest existing parent), for messages."""
    if not path:
        return "unknown"
    p = Path(path)
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        free = shutil.disk_usage(p).free
    except OSError:
        return "unknown"
    return f"{free / 2**20:.1f} MiB"


def _file_in_the_way(path: str) -> Path | None:
    """The nearest of ``path`` and its parents that exists but is not a folder (None if there is none)."""
    p = Path(path)
    for candidate in (p, *p.parents):
        if candidate.exists() or candidate.is_symlink():
            return None if candidate.is_dir() else candidate
    return None


def describe(exc: BaseException) -> str:
    """The one-line message of ``exc``: ENOSPC names the path and free space; a folder that cannot be made
    because a file is in the way names that file; others keep their text."""
    if isinstance(exc, OSError) and exc.errno in (errno.EEXIST, errno.ENOTDIR) and exc.filename:
        blocker = _file_in_the_way(str(exc.filename))
        if blocker is not None:
            inside = "" if str(blocker) == str(exc.filename) else f" (needed for {exc.filename})"
            return (f"{blocker}: is a file, where a folder is needed{inside}; move or remove that file, or choose "
                    f"another output path.")
    if isinstance(exc, OSError) and exc.errno == errno.ENOSPC:
        where = exc.filename or getattr(exc, "lcps_path", None)
        need = getattr(exc, "lcps_needed", None)
        needed = f", about {need / 2**20:.1f} MiB more needed" if need else ""
        return (f"{where or 'output'}: no space left on the device ({_free_space(where)} free{needed}); "
                f"free some space or write elsewhere, then run the command again.")
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in str(exc):
        return f"{exc.filename}: {exc.strerror or exc}"
    if isinstance(exc, KeyError) and exc.args:
        return str(exc.args[0])
    text = str(exc).strip().splitlines()
    if any("Original Traceback" in line for line in text):
        # An error inside a DataLoader worker arrives with the worker's traceback in its message:
        # keep the original exception's last line, which names the file.
        last = [line for line in text if line.strip()][-1].strip()
        kind, _, message = last.partition(": ")
        return message if message and kind.replace(".", "").replace("_", "").isalnum() else last
    first = text[0] if text else ""
    if isinstance(exc, (ValueError, OSError)) and first:
        return first if len(text) == 1 else " ".join(line.strip() for line in text)
    return f"{type(exc).__name__}: {' '.join(line.strip() for line in text)}" if first else type(exc).__name__


@contextmanager
def user_errors(prog: str) -> Iterator[None]:
    """Turn any Exception raised inside into ``prog: error: <one line>`` on stderr and exit code 1."""
    try:
        yield
    except typer.Exit:
        raise
    except Exception as exc:  # noqa: BLE001 - the CLI boundary: every failure is one line
        if os.environ.get("LCPS_DEBUG"):
            raise
        typer.echo(f"{prog}: error: {describe(exc)}", err=True)
        raise typer.Exit(code=1) from None


__all__ = ["describe", "user_errors"]
