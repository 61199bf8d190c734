"""Generated datasets with exact point-to-pixel truth (docs/design.md, Generated dataset).

nuScenes format: ``SynthConfig`` (presets "test", "demo", "full"), ``generate_nuscenes``,
``SynthSummary``, and the truth readers ``load_truth`` / ``load_render``.
SemanticKITTI layout: ``KittiSynthConfig`` (presets "test", "default"), ``generate_semantickitti``,
``KittiSynthSummary``, and ``load_kitti_truth`` / ``load_kitti_render``.
"""

from lcps_prep.synth.config import SynthConfig
from lcps_prep.synth.generate import SynthSummary, generate_nuscenes
from lcps_prep.synth.kitti import KittiSynthSummary, generate_semantickitti, load_kitti_render, load_kitti_truth
from lcps_prep.synth.kitti_config import KittiSynthConfig
from lcps_prep.synth.truth import load_render, load_truth

__all__ = ["KittiSynthConfig", "KittiSynthSummary", "SynthConfig", "SynthSummary", "generate_nuscenes",
           "generate_semantickitti", "load_kitti_render", "load_kitti_truth", "load_render", "load_truth"]
