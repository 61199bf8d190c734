"""Output paths never replace inputs: the checks every CLI runs on its ``--out`` before any work.

A file given as ``--out`` must not be one of the command's inputs, nor an existing file inside an
input folder (a dataset root, a shard or prediction folder), whatever ``--overwrite`` says; an
existing file that is no input is replaced only with ``--overwrite``
(docs/design.md, Untrusted files and outputs).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence


def _same(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return a.resolve() == b.resolve()


def check_output_file(out: Path, inputs: Sequence[Path], overwrite: bool, flag: str = "--out") -> None:
    """Refuse ``out`` (a file the command is about to write) when it would replace something it must not.

    Args:
        out: the output file.
        inputs: the command's input files and folders (missing ones are skipped).
        overwrite: an existing file that is no input may be replaced.
        flag: the option named in the messages.

    Raises:
        ValueError: ``out`` is an input or an existing file inside an input folder, is a folder, has a file in the place of
            one of its folders, or exists without ``overwrite`` (the message names it and what to do).
    """
    target = out.resolve()
    for given in inputs:
        path = Path(given)
        if not path.exists():
            continue
        if (out.exists() and _same(out, path)) or target == path.resolve():
            raise ValueError(f"{flag} {out}: is this command's input {path}; it is never written over "
                             f"(not even with --overwrite); choose another {flag} file.")
        if path.is_dir() and path.resolve() in target.parents and out.exists():
            raise ValueError(f"{flag} {out}: is a file of the input folder {path}; it is never written over (not "
                             f"even with --overwrite); choose another {flag} file.")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{parent}: is a file, where a folder is needed (for {flag} {out}); move or remove "
                                 f"that file, or choose another output path.")
            break
    if out.is_dir():
        raise ValueError(f"{flag} {out}: is a folder; pass the path of the file to write (e.g. {out / 'metrics.json'}).")
    if out.exists() and not overwrite:
        raise ValueError(f"{flag} {out}: exists; pass --overwrite to replace it, or choose another {flag} file.")


__all__ = ["check_output_file"]
