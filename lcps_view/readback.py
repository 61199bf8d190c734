"""Read a Rerun recording back with Rerun's own loader (``rerun.chunk.RrdReader``): what tests and
notebooks check a recording against."""

from __future__ import annotations

import os
from collections import defaultdict
from typing import Any

from schemas.extras import require


def read_recording(path: str | os.PathLike) -> dict[str, dict[str, list[Any]]]:
    """Every logged component of every entity of a .rrd file.

    Args:
        path: the .rrd file.

    Returns:
        entity path (e.g. "/lidar/points/class") -> component column (e.g. "Points3D:positions",
        plus the timeline columns "frame" and "timestamp") -> one Python value per logged row,
        rows of all chunks of that entity in file order (a batch component is a list per row).

    Raises:
        MissingExtraError: rerun-sdk is not installed (the ``viewer`` extra).
    """
    require("rerun", "rerun-sdk", "viewer", "reading a Rerun recording")
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, list[Any]]] = defaultdict(lambda: defaultdict(list))
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.startswith("rerun.controls"):
                continue
            out[chunk.entity_path][name].extend(batch.column(name).to_pylist())
    return {e: dict(cols) for e, cols in out.items()}


__all__ = ["read_recording"]
