"""Generated nuScenes-format dataset with exact point-to-pixel truth (SPEC §13).

Public API: ``SynthConfig`` (presets "test", "demo", "full"), ``generate_nuscenes``,
``SynthSummary``, and the truth readers ``load_truth`` / ``load_render``.
"""

from lcps_prep.synth.config import SynthConfig
from lcps_prep.synth.generate import SynthSummary, generate_nuscenes
from lcps_prep.synth.truth import load_render, load_truth

__all__ = ["SynthConfig", "SynthSummary", "generate_nuscenes", "load_render", "load_truth"]
