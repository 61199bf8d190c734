"""``lcps-predict`` writes only where it wrote before: the checks on ``--out`` before anything is written.

An output folder may hold only lcps-predict outputs, each known by its identity file
(``<eval_set>/lcps_predict.json`` for nuScenes, ``lcps_predict.json`` at the root for
SemanticKITTI), which lists every file that run wrote with its sha256. ``--out`` is refused when it
is an input (a dataset root, a shard folder, a run folder) or holds any file no identity file lists;
an earlier output of the same eval set (SemanticKITTI: any earlier output) is replaced only with
``--overwrite``, and then only its own files go (docs/design.md, Untrusted files and outputs).
"""

from __future__ import annotations

import json
from pathlib import Path

from lcps_model.infer.export.commit import IDENTITY_NAME, STAGING_PREFIX

SUBMISSION_NAME = "submission.json"


def input_kind(folder: Path) -> str | None:
    """What input ``folder`` is, if it looks like one: a nuScenes or SemanticKITTI dataset root, a shard
    folder or an lcps-train run folder (None otherwise)."""
    if (folder / "manifest.json").is_file():
        return "a shard folder (it holds manifest.json)"
    versions = [p.name for p in folder.glob("v1.0-*") if p.is_dir()]
    if versions or (folder / "samples").is_dir() or (folder / "sweeps").is_dir():
        return f"a nuScenes dataset root (it holds {(versions or ['samples/'])[0]})"
    if any(p.is_dir() for p in folder.glob("sequences/*/velodyne")):
        return "a SemanticKITTI dataset root (it holds sequences/*/velodyne)"
    if (folder / "config.json").is_file() and any((folder / n).is_file() for n in ("last.pt", "best.pt", "metrics.jsonl")):
        return "an lcps-train run folder"
    return None


def _owned_by(out: Path, marker: Path) -> set[str]:
    """The files (relative to ``out``) that the identity file ``marker`` says its run wrote, itself included;
    empty for a file that is no lcps-predict identity."""
    try:
        data = json.loads(marker.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return set()
    if not isinstance(data, dict) or not isinstance(data.get("files"), dict):
        return set()
    rel = marker.relative_to(out).as_posix()
    owned = {rel, *(str(k) for k in data["files"])}
    if data.get("format") == "nuscenes" and data.get("eval_set"):
        owned.add(f"{data['eval_set']}/{SUBMISSION_NAME}")
    return owned


def owned_files(out: Path) -> dict[str, set[str]]:
    """Identity file (relative path) -> the files it lists, for every lcps-predict output in ``out``."""
    markers = [out / IDENTITY_NAME, *out.glob(f"*/{IDENTITY_NAME}")]
    return {m.relative_to(out).as_posix(): _owned_by(out, m) for m in markers if m.is_file()}


def _in_passing(rel: str) -> bool:
    """Staging folders (``.lcps-predict-<pid>.tmp``) and the parts a commit renames away
    (``.<name>.old-<pid>``), of any run: lcps-predict's, and cleaned up by it."""
    parts = rel.split("/")
    return parts[0].startswith(STAGING_PREFIX) or any(p.startswith(".") and ".old-" in p for p in parts)


def check_prediction_out(out: Path, marker: str, overwrite: bool) -> set[str]:
    """Refuse an ``--out`` that lcps-predict must not write into (before anything is written).

    Args:
        out: the output root.
        marker: the identity file this run will write, relative to ``out`` (``<eval_set>/lcps_predict.json``
            or ``lcps_predict.json``).
        overwrite: an earlier output with the same identity file may be replaced.

    Returns:
        The earlier output's files (relative to ``out``) that the commit replaces or removes: only files
        that output's identity file lists.

    Raises:
        ValueError: ``out`` is a file, an input folder or inside a dataset root or shard folder, holds files
            no lcps-predict identity lists, or holds the earlier output without ``overwrite`` (each names
            the folder or file and what to do).
    """
    for parent in out.resolve().parents:  # a folder inside a dataset root or a shard folder is theirs
        kind = input_kind(parent)
        if kind is not None and "run folder" not in kind:
            raise ValueError(f"--out {out}: lies inside {parent}, {kind}; lcps-predict never writes into its "
                             f"inputs: choose a folder outside it.")
    if not out.exists():
        return set()
    if not out.is_dir():
        raise ValueError(f"--out {out}: is a file; lcps-predict writes a folder: choose a new or empty folder.")
    kind = input_kind(out)
    if kind is not None:
        raise ValueError(f"--out {out}: is {kind}; lcps-predict never writes into its inputs (not even with "
                         f"--overwrite): choose a new or empty folder.")
    outputs = owned_files(out)
    owned = set().union(*outputs.values()) if outputs else set()
    for path in out.rglob("*"):  # stops at the first foreign file (a wrong --out may be a large tree)
        rel = path.relative_to(out).as_posix()
        if not path.is_dir() and rel not in owned and not _in_passing(rel):
            raise ValueError(f"--out {out}: holds files that lcps-predict did not write (e.g. {path}); it never "
                             f"writes over them (not even with --overwrite): choose a new or empty folder.")
    earlier = outputs.get(marker, set())
    if earlier and not overwrite:
        raise ValueError(f"--out {out}: holds an earlier lcps-predict output ({out / marker}); pass --overwrite to "
                         f"replace it, or choose another folder.")
    return earlier


__all__ = ["SUBMISSION_NAME", "check_prediction_out", "input_kind", "owned_files"]
