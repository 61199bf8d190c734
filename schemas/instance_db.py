"""The instance database of a SemanticKITTI shard folder: the thing instances that copy-paste draws from.

``lcps-prep semantickitti`` writes ``OUT/instances/instances.parquet`` (:data:`INSTANCE_DB_FILE`) after
the shards, from the folder's own frames, so a training folder's database holds training instances
only. One row per instance: a thing instance is every point of a frame with one whole raw label
(``semantic | instance << 16``) whose train class is a thing, kept when it has at least
``min_points`` points (the official database rule: 10). The class travels as the raw label, like the
points table's ``raw_label``; the manifest's class block maps it. Rows are in frame order, then by
raw label; row groups hold :data:`ROWS_PER_GROUP` instances, so reading one instance decodes a few
hundred instances at most.

The manifest's ``extra["instance_db"]`` records the file (:func:`db_record`): version, counts per
class, ``bytes`` and ``sha256``; or ``{"written": false, "reason": ...}`` when it was not written.
Readers refuse another major version (:func:`check_db_version`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from schemas.verify import CorruptShardError, open_parquet, read_row_group

INSTANCE_DB_VERSION = "1.0"
"""``MAJOR.MINOR`` of :data:`instance_db_schema`. Readers refuse another MAJOR."""

INSTANCE_DB_FILE = "instances/instances.parquet"
"""Path of the database inside a shard folder."""

MANIFEST_KEY = "instance_db"
"""Key of the database's record in the manifest's ``extra``."""

ROWS_PER_GROUP = 256
"""Instances per Parquet row group."""

MIN_POINTS = 10
"""Smallest instance stored (the official database script's ``min_points``)."""

instance_db_schema = pa.schema(
    [
        pa.field("lidar_token", pa.string(), nullable=False, metadata={"doc": "source frame (points table's lidar_token)"}),
        pa.field("raw_label", pa.uint32(), nullable=False,
                 metadata={"doc": "SemanticKITTI .label value of every point of the instance (sem | inst<<16)"}),
        pa.field("num_points", pa.int32(), nullable=False, metadata={"doc": "points of the instance"}),
        pa.field("point_index", pa.list_(pa.int32()), nullable=False,
                 metadata={"doc": "rows of the points in the source frame's points table"}),
        pa.field("x", pa.list_(pa.float32()), nullable=False, metadata={"doc": "source LiDAR frame, metres"}),
        pa.field("y", pa.list_(pa.float32()), nullable=False, metadata={"doc": "source LiDAR frame, metres"}),
        pa.field("z", pa.list_(pa.float32()), nullable=False, metadata={"doc": "source LiDAR frame, metres"}),
        pa.field("intensity", pa.list_(pa.float32()), nullable=False, metadata={"doc": "remission as stored, 0..1"}),
    ],
    metadata={"instance_db_version": INSTANCE_DB_VERSION},
)
"""One row per thing instance; every list column holds the instance's points in the same order."""


class InstanceDbError(ValueError):
    """The instance database is missing, of another version, or disagrees with the manifest."""


def db_record(instances: int, points: int, per_class: dict[str, int], digest: dict[str, Any]) -> dict[str, Any]:
    """The manifest record of a written database.

    Args:
        instances: rows written.
        points: points over all rows.
        per_class: train class name -> instances.
        digest: ``{"bytes", "sha256"}`` of the file.
    """
    return {"written": True, "file": INSTANCE_DB_FILE, "version": INSTANCE_DB_VERSION, "min_points": MIN_POINTS,
            "instances": int(instances), "points": int(points), "per_class": dict(per_class), **digest}


def check_db_version(found: str, where: str) -> None:
    """Raise InstanceDbError unless ``found`` has :data:`INSTANCE_DB_VERSION`'s major version."""
    try:
        major = int(str(found).split(".")[0])
    except ValueError:
        raise InstanceDbError(f"{where}: instance database version {found!r} is not of the form MAJOR.MINOR") from None
    if major != int(INSTANCE_DB_VERSION.split(".")[0]):
        raise InstanceDbError(f"{where}: instance database version {found}, this toolkit reads major version "
                              f"{INSTANCE_DB_VERSION.split('.')[0]}; re-run `lcps-prep semantickitti` to rewrite it.")


class InstanceDatabase:
    """Random access to the instances of ``OUT/instances/instances.parquet``.

    The small columns (source frame, raw label, point count) are read at open; an instance's points
    are read on demand, one row group at a time (the last few kept), with page checksums verified.

    Args:
        folder: the shard folder.
        record: the manifest's ``extra["instance_db"]`` (its version and size are checked).

    Raises:
        InstanceDbError: no database recorded or on disk (names the folder and the command that writes
            it), another version, or a size that differs from the record.
    """

    def __init__(self, folder: str | os.PathLike, record: dict[str, Any] | None) -> None:
        self.folder = Path(folder)
        self.path = self.folder / INSTANCE_DB_FILE
        how = (f"write it with `lcps-prep semantickitti --root ... --out {self.folder}` (without --no-instance-db), "
               f"or turn copy-paste off (--set augment.copy_paste.enabled=false)")
        if not record or not record.get("written"):
            why = f" ({record['reason']})" if record and record.get("reason") else ""
            raise InstanceDbError(f"{self.folder}: copy-paste needs the shard folder's instance database, and its "
                                  f"manifest records none{why}; {how}.")
        check_db_version(record.get("version", "?"), str(self.folder / "manifest.json"))
        if not self.path.is_file():
            raise InstanceDbError(f"{self.path}: the instance database the manifest records is missing; {how}.")
        size = self.path.stat().st_size
        if "bytes" in record and size != int(record["bytes"]):
            raise CorruptShardError(f"{self.path}: {size} bytes, the manifest records {record['bytes']}; the file is "
                                    f"corrupt or was changed after prep; re-run `lcps-prep semantickitti` to rewrite it.")
        self._file = open_parquet(self.path)
        meta = self._file.schema_arrow.metadata or {}
        check_db_version(meta.get(b"instance_db_version", b"?").decode(), str(self.path))
        small = self._file.read(columns=["lidar_token", "raw_label", "num_points"])
        self.lidar_token: list[str] = small.column("lidar_token").to_pylist()
        self.raw_label: np.ndarray = small.column("raw_label").to_numpy().astype(np.int64)  # (M,)
        self.num_points: np.ndarray = small.column("num_points").to_numpy().astype(np.int64)  # (M,)
        sizes = [self._file.metadata.row_group(g).num_rows for g in range(self._file.num_row_groups)]
        self._group_start = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self._cache: dict[int, pa.Table] = {}

    def __len__(self) -> int:
        return len(self.raw_label)

    def __getstate__(self) -> dict:
        # An open file does not cross process boundaries; each DataLoader worker reopens its own.
        return {**self.__dict__, "_file": None, "_cache": {}}

    def points(self, row: int) -> tuple[np.ndarray, np.ndarray]:
        """The points of instance ``row``.

        Returns:
            xyz: (n, 3) float32, source LiDAR frame, metres.
            intensity: (n,) float32 remission.
        """
        if not 0 <= row < len(self):
            raise IndexError(f"{self.path}: instance {row} out of range 0..{len(self) - 1}.")
        group = int(np.searchsorted(self._group_start, row, side="right") - 1)
        table = self._cache.get(group)
        if table is None:
            if self._file is None:
                self._file = open_parquet(self.path)
            table = read_row_group(self._file, self.path, group, columns=["x", "y", "z", "intensity"])
            if len(self._cache) >= 4:
                self._cache.pop(next(iter(self._cache)))
            self._cache[group] = table
        i = row - int(self._group_start[group])
        cols = [table.column(c)[i].values.to_numpy() for c in ("x", "y", "z", "intensity")]
        return np.stack(cols[:3], axis=1).astype(np.float32, copy=False), cols[3].astype(np.float32, copy=False)


__all__ = ["INSTANCE_DB_FILE", "INSTANCE_DB_VERSION", "MANIFEST_KEY", "MIN_POINTS", "ROWS_PER_GROUP", "InstanceDatabase",
           "InstanceDbError", "check_db_version", "db_record", "instance_db_schema"]
