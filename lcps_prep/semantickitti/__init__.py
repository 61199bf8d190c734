"""SemanticKITTI reader: KITTI odometry sequences (velodyne, labels, colour images, calib, poses, times)."""

from lcps_prep.errors import PrepError
from lcps_prep.semantickitti.calib import KittiCalib, read_calib
from lcps_prep.semantickitti.files import png_size, read_labels, read_poses, read_scan, read_times
from lcps_prep.semantickitti.reader import CAMERAS, COMPENSATION_NOTE, SPLITS, SemanticKittiReader, frame_token, sequence_name

__all__ = [
    "CAMERAS", "COMPENSATION_NOTE", "SPLITS", "KittiCalib", "PrepError", "SemanticKittiReader", "frame_token",
    "png_size", "read_calib", "read_labels", "read_poses", "read_scan", "read_times", "sequence_name",
]
