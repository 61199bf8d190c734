"""Rerun recordings of shard frames (``lcps-prep view``); imports only ``schemas`` of this toolkit.

The ``rerun`` package is optional (the ``viewer`` extra); it is imported when a recording is made.
"""

from lcps_view.recording import (
    CAMERAS,
    LIDAR,
    POINTS_CLASS,
    POINTS_DEPTH,
    RecordingSummary,
    log_frame,
    open_recording,
    require_rerun,
    stored_pinhole,
    stored_positions,
    write_frame_recording,
)
from lcps_view.readback import read_recording

__all__ = ["CAMERAS", "LIDAR", "POINTS_CLASS", "POINTS_DEPTH", "RecordingSummary", "log_frame", "open_recording",
           "read_recording", "require_rerun", "stored_pinhole", "stored_positions", "write_frame_recording"]
