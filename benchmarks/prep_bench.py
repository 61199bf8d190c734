"""Prep throughput on nuScenes-size frames: per-stage breakdown and end-to-end frames/s, 1 vs 2 workers.

Input: the real scene-0061 keyframe (34,688 points, six 1600x900 JPEGs) served as N distinct frames
(env LCPS_REALDATA, default <repo>/../shared/realdata); without it, one scene of the synth "full"
preset (1600x900) with a few keyframes is generated first.

Targets (the issue): >= 20 frames/s per worker at image scale 0.4, projection < 5 ms per frame.

    python benchmarks/prep_bench.py [--frames 32] [--workers 1 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from lcps_prep.config import PrepConfig
from lcps_prep.frame_rows import align_frame, build_tables, check_frame, encode_images
from lcps_prep.nuscenes import NuScenesReader
from lcps_prep.prep import run_prep
from lcps_prep.records import FrameRef
from lcps_prep.shard_writer import write_shard

REPO = Path(__file__).resolve().parents[1]


class RepeatedReader:
    """Serves each keyframe of a real reader ``copies`` times under distinct tokens (one scene)."""

    def __init__(self, base: NuScenesReader, copies: int) -> None:
        self.base = base
        self.cameras = base.cameras
        self.has_lidarseg, self.has_panoptic = base.has_lidarseg, base.has_panoptic
        self._source = [r.lidar_token for r in base.keyframes(base.select_scenes())]
        self._copies = copies

    def select_scenes(self, split=None, scenes=None) -> list[str]:
        return ["bench"]

    def keyframes(self, scene_names) -> list[FrameRef]:
        return [FrameRef(f"{i:06d}", "bench") for i in range(self._copies)]

    def load_frame(self, lidar_token: str):
        i = int(lidar_token)
        frame = self.base.load_frame(self._source[i % len(self._source)])
        return dataclasses.replace(frame, lidar_token=lidar_token, scene_name="bench")


def _reader(work: Path, frames: int) -> tuple[RepeatedReader, str]:
    real = Path(os.environ.get("LCPS_REALDATA", REPO.parent / "shared" / "realdata")) / "nuscenes"
    if (real / "v1.0-mini").is_dir():
        return RepeatedReader(NuScenesReader(real, "v1.0-mini"), frames), str(real)
    from lcps_prep.synth import SynthConfig, generate_nuscenes

    cfg = dataclasses.replace(SynthConfig.preset("full"), scenes=("scene-0061",), keyframes_per_scene=3,
                              lidar_sweeps=False, camera_sweeps=False)
    root = work / "synth"
    generate_nuscenes(cfg, root)
    return RepeatedReader(NuScenesReader(root, cfg.version), frames), str(root)


def stage_breakdown(reader: RepeatedReader, config: PrepConfig, frames: int, out: Path) -> dict[str, float]:
    """Mean milliseconds per frame of each stage, single process."""
    t = {"read": 0.0, "project": 0.0, "images": 0.0, "tables": 0.0, "write": 0.0}
    tables = []
    for ref in reader.keyframes(["bench"])[:frames]:
        t0 = time.perf_counter()
        frame = reader.load_frame(ref.lidar_token)
        check_frame(frame)
        t1 = time.perf_counter()
        alignments = align_frame(frame, config)
        t2 = time.perf_counter()
        images = encode_images(frame, config)
        t3 = time.perf_counter()
        tables.append(build_tables(frame, alignments, images, config))
        t4 = time.perf_counter()
        t["read"] += t1 - t0
        t["project"] += t2 - t1
        t["images"] += t3 - t2
        t["tables"] += t4 - t3
    for start in range(0, len(tables), config.frames_per_shard):
        t0 = time.perf_counter()
        chunk = tables[start : start + config.frames_per_shard]
        write_shard(out, f"part-{start:05d}", chunk, list(range(start, start + len(chunk))), [])
        t["write"] += time.perf_counter() - t0
    return {k: 1000.0 * v / frames for k, v in t.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=32)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--image-scale", type=float, default=0.4)
    parser.add_argument("--full-decode", dest="fast_decode", action="store_false", help="PrepConfig.fast_decode=False (full-size JPEG decode)")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="lcps_prep_bench_"))
    try:
        reader, root = _reader(work, args.frames)
        config = PrepConfig(root=root, image_scale=args.image_scale, fast_decode=args.fast_decode)
        frame = reader.load_frame("000000")
        print(f"input {root}: {len(frame.points)} points, {len(frame.cameras)} cameras "
              f"{frame.cameras[0].width}x{frame.cameras[0].height}, scale {args.image_scale}, fast_decode {args.fast_decode}, {args.frames} frames")
        ms = stage_breakdown(reader, config, args.frames, work / "stages")
        total = sum(ms.values())
        print("per-frame stages (1 process): " + "  ".join(f"{k} {v:.1f} ms" for k, v in ms.items())
              + f"  total {total:.1f} ms ({1000.0 / total:.1f} frames/s)")
        print(f"projection {ms['project']:.2f} ms/frame (target < 5 ms): {'ok' if ms['project'] < 5 else 'MISSED'}")
        for w in args.workers:
            out = work / f"w{w}"
            result = run_prep(config, out, workers=w, reader=reader, progress=False)
            fps = args.frames / result.seconds
            print(f"run_prep workers={w}: {result.seconds:.2f} s, {fps:.1f} frames/s, {fps / w:.1f} frames/s per worker "
                  f"(target >= 20 per worker): {'ok' if fps / w >= 20 else 'MISSED'}  "
                  f"[{os.cpu_count()} CPUs on this machine]")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
