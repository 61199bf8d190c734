"""nuScenes reader: the JSON tables and sensor files on disk, without the devkit."""

from lcps_prep.errors import PrepError
from lcps_prep.nuscenes.reader import CAMERAS, LIDAR_CHANNEL, NuScenesReader
from lcps_prep.nuscenes.sensor_files import decode_image
from lcps_prep.nuscenes.splits import load_splits

__all__ = ["CAMERAS", "LIDAR_CHANNEL", "NuScenesReader", "PrepError", "decode_image", "load_splits"]
