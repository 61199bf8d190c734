"""Load nuScenes JSON tables into ``token -> record`` dicts, keeping only what prep needs."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from pathlib import Path

from lcps_prep.errors import PrepError
from lcps_prep.nuscenes.json_stream import iter_json_records
from lcps_prep.nuscenes.table_filter import FilterFallback, select_records

# Fields every record of a table must carry for the reader; records keep only these.
TABLE_FIELDS: dict[str, tuple[str, ...]] = {
    "sensor": ("token", "channel", "modality"),
    "calibrated_sensor": ("token", "sensor_token", "translation", "rotation", "camera_intrinsic"),
    "ego_pose": ("token", "timestamp", "translation", "rotation"),
    "scene": ("token", "name", "first_sample_token", "last_sample_token"),
    "sample": ("token", "timestamp", "scene_token", "next"),
    "sample_data": (
        "token", "sample_token", "ego_pose_token", "calibrated_sensor_token",
        "timestamp", "is_key_frame", "filename", "width", "height",
    ),
    "lidarseg": ("token", "filename"),
    "panoptic": ("token", "filename"),
}
# Fields kept when present. Label records name their LiDAR keyframe by sample_data_token; the
# release also makes their own token equal to it, which is the fallback.
OPTIONAL_FIELDS: dict[str, tuple[str, ...]] = {"lidarseg": ("sample_data_token",), "panoptic": ("sample_data_token",)}


def table_path(version_dir: Path, name: str) -> Path:
    """``<root>/<version>/<name>.json``."""
    return version_dir / f"{name}.json"


def require_table(version_dir: Path, name: str) -> Path:
    """The path of a table that must exist.

    Raises:
        PrepError: the file is missing (lists the tables that are there).
    """
    path = table_path(version_dir, name)
    if not path.is_file():
        present = sorted(p.name for p in version_dir.glob("*.json"))
        raise PrepError(
            f"{path}: nuScenes table '{name}.json' not found; the folder holds {present or 'no .json files'}. "
            f"Extract the complete metadata archive of this version into {version_dir}."
        )
    return path


def load_table(
    path: Path,
    keep: Callable[[dict], bool] | None = None,
    fields: Iterable[str] | None = None,
    select: tuple[str, set[str]] | None = None,
) -> dict[str, dict]:
    """Index a table by token, optionally keeping a subset of its records.

    Args:
        path: ``<name>.json``; its stem selects the required fields from TABLE_FIELDS.
        keep: predicate on a (full) record; records it rejects are dropped before indexing.
        fields: fields every kept record must have and keeps (default: TABLE_FIELDS of the table).
            OPTIONAL_FIELDS of the table are kept too where present.
        select: (field, values): only records whose string ``field`` is in ``values`` are decoded at
            all (a byte search, see table_filter; the others are never parsed), then ``keep`` applies.

    Returns:
        dict token -> record holding only the kept fields, in file order.

    Raises:
        PrepError: a kept record lacks a field or repeats a token (names file and token).
    """
    wanted = tuple(fields) if fields is not None else TABLE_FIELDS[path.stem]
    optional = OPTIONAL_FIELDS.get(path.stem, ())
    try:
        return _index(path, _records(path, select), keep, wanted, optional)
    except FilterFallback:
        # An unexpected layout for the byte search: decode every record, keep the same ones.
        field, values = select
        return _index(path, (r for r in iter_json_records(path) if r.get(field) in values), keep, wanted, optional)


WHOLE_FILE_BYTES = 1 << 25
"""Tables up to this size (trainval's sample, calibrated_sensor, lidarseg, panoptic: 4-8 MB) are decoded
in one ``json.loads`` (C decoder, about 5x faster than record by record); larger ones are streamed."""


def _records(path: Path, select: tuple[str, set[str]] | None) -> Iterable[dict]:
    if select is not None:
        field, values = select
        return select_records(path, field, values)
    if path.stat().st_size <= WHOLE_FILE_BYTES:
        try:
            records = json.loads(path.read_bytes())
        except ValueError:
            records = None
        if isinstance(records, list) and all(isinstance(r, dict) for r in records):
            return records
    # Large, or damaged: the streaming decoder (its errors name the position of the damage).
    return iter_json_records(path)


def _index(path: Path, records: Iterable[dict], keep: Callable[[dict], bool] | None, wanted: tuple[str, ...],
           optional: tuple[str, ...]) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for record in records:
        if keep is not None and not keep(record):
            continue
        missing = [f for f in wanted if f not in record]
        if missing:
            raise PrepError(
                f"{path}: record {record.get('token', '<no token>')!r} lacks field(s) {missing}; "
                f"expected {list(wanted)}. The table does not follow the nuScenes schema: re-extract it."
            )
        token = record["token"]
        if token in out:
            raise PrepError(f"{path}: token {token!r} appears twice; tokens must be unique. Re-extract the table.")
        out[token] = {f: record[f] for f in wanted}
        out[token].update({f: record[f] for f in optional if f in record})
    return out


def resolve(table: dict[str, dict], token: str, path: Path, referrer: str) -> dict:
    """The record of ``token`` in a loaded table.

    Args:
        table: from load_table.
        token: the token to look up.
        path: the table file (for the message).
        referrer: who refers to it, e.g. "sample_data 'abc' field ego_pose_token".

    Raises:
        PrepError: no such token.
    """
    try:
        return table[token]
    except KeyError:
        raise PrepError(
            f"{path}: no record with token {token!r} (referenced by {referrer}). "
            f"The tables of this version are inconsistent: re-extract the metadata archive."
        ) from None
