"""Names that become paths are checked where they are read (docs/design.md, Untrusted files and outputs).

A LiDAR token, a shard name, a scene name or an eval set ends up as a file or folder name
(``OUT/panoptic/<eval_set>/<token>_panoptic.npz``, ``OUT/points/<shard>.parquet``). Read from a
manifest, a Parquet table or a dataset's JSON, such a name is data someone else wrote: ``../../x``
would write outside ``--out``. So each is checked where it enters, against the pattern its writer
uses, and refused with the file it came from.
"""

from __future__ import annotations

import re

SHARD_NAME = re.compile(r"^part-[0-9]{5,}$")
"""Shard file stems as ``lcps_prep.shard_writer.shard_name`` writes them."""
NUSCENES_TOKEN = re.compile(r"^[0-9a-f]{32}$")
"""nuScenes tokens: 32 lower-case hex digits."""
KITTI_TOKEN = re.compile(r"^[0-9]{2}_[0-9]{6}$")
"""SemanticKITTI frame tokens: 'SS_NNNNNN' (sequence, scan)."""
_COMPONENT = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,199}$")


def is_path_component(name: object) -> bool:
    """Whether ``name`` is one harmless file-name component: letters, digits, '_', '-', '.', starting
    with a letter or digit, no '..', at most 200 characters (no separator, no hidden or parent name)."""
    return isinstance(name, str) and bool(_COMPONENT.match(name)) and ".." not in name


def check_path_component(name: object, what: str, where: str) -> str:
    """``name`` when :func:`is_path_component`.

    Args:
        name: the value read.
        what: what it is, e.g. "lidar_token", "scene name".
        where: the file it was read from (named first in the message).

    Raises:
        ValueError: naming ``where``, the value and the rule.
    """
    if not is_path_component(name):
        raise ValueError(f"{where}: {what} {name!r} is not a plain file-name component (letters, digits, '_', '-', "
                         f"'.'; no path separator, no '..'); it would name a path outside the output folder, so the "
                         f"file is refused. Re-run `lcps-prep` on the original dataset.")
    return name


def check_shard_name(name: object, where: str) -> str:
    """``name`` when it matches :data:`SHARD_NAME` ('part-NNNNN').

    Raises:
        ValueError: naming ``where`` and the value.
    """
    if not isinstance(name, str) or not SHARD_NAME.match(name):
        raise ValueError(f"{where}: shard name {name!r} is not of the form 'part-NNNNN' that lcps-prep writes; "
                         f"the manifest was changed after prep: re-run `lcps-prep` to rewrite it.")
    return name


def check_nuscenes_token(token: object, where: str) -> str:
    """``token`` when it is a nuScenes token (:data:`NUSCENES_TOKEN`, 32 hex digits).

    Raises:
        ValueError: naming ``where`` and the value.
    """
    if not isinstance(token, str) or not NUSCENES_TOKEN.match(token):
        raise ValueError(f"{where}: {token!r} is not a nuScenes token (32 hex digits), so it cannot name a "
                         f"benchmark file; were these shards prepped from the real nuScenes tables?")
    return token


__all__ = ["KITTI_TOKEN", "NUSCENES_TOKEN", "SHARD_NAME", "check_nuscenes_token", "check_path_component",
           "check_shard_name", "is_path_component"]
