"""Evaluation metrics: panoptic quality (PQ, SQ, RQ, PQ-dagger) and mIoU, nuScenes-devkit exact."""

from lcps_model.metrics.panoptic import PanopticEvaluator, frame_panoptic_counts
from lcps_model.metrics.panoptic_result import PanopticResult, format_table

__all__ = ["PanopticEvaluator", "PanopticResult", "format_table", "frame_panoptic_counts"]
