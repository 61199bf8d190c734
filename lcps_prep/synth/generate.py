"""generate_nuscenes: write a complete, labelled nuScenes-format dataset from a SynthConfig."""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from lcps_prep.synth import rig
from lcps_prep.synth.classes import COLOUR_TWINS
from lcps_prep.synth.config import SynthConfig
from lcps_prep.synth.files import prepare_output, write_png
from lcps_prep.synth.scene import SceneWriter
from lcps_prep.synth.tables import Tables, new_token
from lcps_prep.synth.truth import TRUTH_DIR

MARKER = "synth_manifest.json"
_OWNED = ("samples", "sweeps", "lidarseg", "panoptic", "maps", TRUTH_DIR, MARKER)


@dataclass(frozen=True)
class SynthSummary:
    """What generate_nuscenes wrote.

    Attributes:
        out_root: the dataset root (``NuScenes(dataroot=out_root, version=version)``).
        version: the table folder name.
        scenes: scene names in generation order.
        lidar_tokens: LiDAR keyframe sample_data tokens, scene by scene, in time order.
        sample_tokens: sample tokens in the same order.
        n_sample_data: sample_data records (keyframes and sweeps, all channels).
        n_keyframe_points: LiDAR points over all keyframes.
        n_annotations: sample_annotation records.
        colour_twins: pairs of general classes that differ only in colour.
        seconds: wall time of the generation (not written to any file).
    """

    out_root: Path
    version: str
    scenes: tuple[str, ...]
    lidar_tokens: tuple[str, ...]
    sample_tokens: tuple[str, ...]
    n_sample_data: int
    n_keyframe_points: int
    n_annotations: int
    colour_twins: tuple[tuple[int, int], ...]
    seconds: float


def generate_nuscenes(cfg: SynthConfig, out_root: Path, overwrite: bool = False) -> SynthSummary:
    """Generate a nuScenes-format dataset (tables, samples, sweeps, lidarseg, panoptic, maps) and truth.

    Layout under out_root: ``<cfg.version>/*.json`` (13 core tables + lidarseg.json + panoptic.json),
    ``samples/<CH>/`` keyframes, ``sweeps/<CH>/`` non-keyframes, ``maps/<token>.png`` placeholder,
    ``lidarseg/<version>/<lidar_token>_lidarseg.bin`` (uint8 general class),
    ``panoptic/<version>/<lidar_token>_panoptic.npz`` (key ``data``, uint16 general*1000+instance),
    ``synth_truth/`` (exact point-to-pixel truth, see lcps_prep.synth.truth) and ``synth_manifest.json``.
    The same cfg gives the same bytes.

    Args:
        cfg: what to generate (validated here).
        out_root: a new or empty folder, or a previous output together with overwrite=True.
        overwrite: replace a previous generated dataset in out_root.

    Raises:
        ValueError: bad cfg. FileExistsError: out_root not empty (see above).
    """
    started = time.perf_counter()
    cfg.validate()
    out_root = Path(out_root)
    prepare_output(out_root, MARKER, "generate_nuscenes", overwrite,
                   lambda previous: _OWNED + (previous.get("config", {}).get("version", cfg.version), cfg.version))
    manifest = {"generator": "lcps_prep.synth", "status": "incomplete", "config": asdict(cfg)}
    (out_root / MARKER).write_text(json.dumps(manifest, indent=1) + "\n")
    master = np.random.default_rng(cfg.seed)
    token_rng = np.random.default_rng(master.integers(0, 2**63))
    scene_seeds = master.integers(0, 2**63, size=len(cfg.scenes))
    tables = Tables()
    tables.add_static(token_rng)
    for ch in (rig.LIDAR_CHANNEL,) + rig.CAMERA_CHANNELS:
        tables.add("sensor", token=rig.SENSOR_TOKENS[ch], channel=ch,
                   modality="lidar" if ch == rig.LIDAR_CHANNEL else "camera")
    map_token = new_token(token_rng)
    tables.add("map", token=map_token, log_tokens=[], category="semantic_prior", filename=f"maps/{map_token}.png")
    write_png(out_root / "maps" / f"{map_token}.png", np.full((16, 16), 128, dtype=np.uint8))
    lidar_tokens, sample_tokens, n_points = [], [], 0
    for i, name in enumerate(cfg.scenes):
        writer = SceneWriter(cfg, out_root, tables, map_token, i, name,
                             np.random.default_rng(scene_seeds[i]), token_rng)
        res = writer.run()
        lidar_tokens += res.lidar_tokens
        sample_tokens += res.sample_tokens
        n_points += res.n_points
    tables.write(out_root / cfg.version)
    manifest["status"] = "complete"
    (out_root / MARKER).write_text(json.dumps(manifest, indent=1) + "\n")
    return SynthSummary(
        out_root=out_root, version=cfg.version, scenes=tuple(cfg.scenes), lidar_tokens=tuple(lidar_tokens),
        sample_tokens=tuple(sample_tokens), n_sample_data=len(tables.rows["sample_data"]),
        n_keyframe_points=n_points, n_annotations=len(tables.rows["sample_annotation"]),
        colour_twins=COLOUR_TWINS, seconds=time.perf_counter() - started)
