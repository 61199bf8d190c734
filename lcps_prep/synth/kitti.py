"""generate_semantickitti: a SemanticKITTI-layout dataset from the generated street world, with truth.

Layout under out_root (docs/design.md, SemanticKITTI on disk)::

    sequences/XX/velodyne/NNNNNN.bin   float32 N x 4 (x, y, z velodyne frame metres, remission 0..1)
    sequences/XX/labels/NNNNNN.label   uint32 N: raw semantic id | instance id << 16 (0 for stuff)
    sequences/XX/image_2/NNNNNN.png    left colour (BGR PNG), image_3/ the right one
    sequences/XX/calib.txt             P0..P3 (3x4, scaled to the image size) and Tr (cam0_from_velo)
    sequences/XX/poses.txt             cam0 poses in the first scan's cam0 frame; times.txt seconds
    synth_truth/XX/NNNNNN.npz          truth (see below); synth_kitti_manifest.json

The cameras fire with the LiDAR (t2 = t1), so ``pixel ~ P_j @ [Tr; 0 0 0 1] @ [x y z 1]^T`` is the
whole alignment. Truth comes from the world model, not from the written files: for each point and
camera (image_2, image_3) ``uv_<cam>`` (N, 2) float64 true pixel (nan behind the camera),
``depth_<cam>`` (N,) float64 camera depth, ``visible_<cam>`` (N,) bool (in front, inside
0..W-1 x 0..H-1, not occluded), plus ``points_global`` (N, 3) float64, ``object_id`` (N,) int32
(0 ground, k + 1 primitive k) and ``general`` (N,) uint8 world class. With write_truth_images,
``NNNNNN_<cam>_render.npz`` holds ``object_id`` / ``general`` / ``depth`` (H, W) images.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from lcps_prep.synth import kitti_rig as KR
from lcps_prep.synth.camera import render_camera
from lcps_prep.synth.files import prepare_output, write_npz, write_png
from lcps_prep.synth.kitti_config import KittiSynthConfig
from lcps_prep.synth.kitti_files import write_calib, write_label, write_poses, write_scan, write_times
from lcps_prep.synth.lidar import Sweep, lidar_sweep
from lcps_prep.synth.path import EgoPath, pose_matrix
from lcps_prep.synth.truth import point_object_ids, true_pixels
from lcps_prep.synth.world import World, build_world

MARKER = "synth_kitti_manifest.json"
TRUTH_DIR = "synth_truth"
SCAN_PERIOD = 0.1
"""Seconds between scans (10 Hz)."""


@dataclass(frozen=True)
class KittiSynthSummary:
    """What generate_semantickitti wrote.

    Attributes:
        out_root: the dataset root (holds ``sequences/``).
        sequences: sequence names in generation order.
        n_points: (sequence, scan) -> point count, in generation order.
        seconds: wall time (not written to any file).
    """

    out_root: Path
    sequences: tuple[str, ...]
    n_points: dict
    seconds: float


def raw_labels(world: World, sweep: Sweep) -> tuple[np.ndarray, np.ndarray]:
    """(N,) uint32 raw SemanticKITTI semantic ids and (N,) uint32 instance ids (0 unless a thing)."""
    table = np.zeros(256, dtype=np.uint32)
    for general, raw in KR.RAW_FROM_GENERAL.items():
        table[general] = raw
    semantic = table[sweep.general]
    inst = np.where(sweep.prim >= 0, world.instance[np.maximum(sweep.prim, 0)], 0).astype(np.uint32)
    inst[~np.isin(semantic, KR.RAW_THINGS)] = 0
    return semantic, inst


def sequence_rig(cfg: KittiSynthConfig) -> tuple[dict[str, np.ndarray], dict[str, tuple[np.ndarray, np.ndarray]]]:
    """The calibration of every sequence at the configured image size.

    Returns:
        calib: "P0".."P3" (3, 4) scaled projections and "Tr" (4, 4) cam0_from_velo, float64.
        cameras: "image_2"/"image_3" -> (K (3, 3), velo_from_cam (4, 4)) float64.
    """
    calib = {k: KR.scaled_projection(KR.projection_matrix(k), cfg.width, cfg.height) for k in KR.PROJECTIONS_00}
    calib["Tr"] = KR.cam0_from_velo()
    velo_from_cam0 = np.linalg.inv(calib["Tr"])
    cameras = {}
    for cam in KR.CAMERAS:
        k, camj_from_cam0 = KR.split_projection(calib[KR.CAMERA_PROJECTION[cam]])
        cameras[cam] = (k, velo_from_cam0 @ np.linalg.inv(camj_from_cam0))
    return calib, cameras


def global_from_velo(path: EgoPath, t: float) -> np.ndarray:
    """(4, 4) float64 velodyne pose at t seconds: on the path, VELODYNE_HEIGHT above the ground."""
    pos, yaw = path.ego_pose(t)
    return pose_matrix(pos + np.array([0.0, 0.0, KR.VELODYNE_HEIGHT]), yaw)


def _sequence(cfg: KittiSynthConfig, root: Path, seq: str, rng: np.random.Generator) -> dict:
    start = (float(rng.uniform(200, 1800)), float(rng.uniform(200, 1800)))
    path = EgoPath(start, float(rng.uniform(-np.pi, np.pi)), cfg.ego_speed, cfg.yaw_rate)
    world = build_world(path, (cfg.scans_per_sequence - 1) * SCAN_PERIOD, cfg.n_moving, cfg.n_far, rng)
    calib, cameras = sequence_rig(cfg)
    seq_dir = root / "sequences" / seq
    velo_from_cam0 = np.linalg.inv(calib["Tr"])
    times = np.arange(cfg.scans_per_sequence) * SCAN_PERIOD
    first_cam0 = global_from_velo(path, 0.0) @ velo_from_cam0
    poses, counts = [], {}
    for i, t in enumerate(times):
        name = f"{i:06d}"
        g_velo = global_from_velo(path, float(t))
        poses.append(np.linalg.inv(first_cam0) @ g_velo @ velo_from_cam0)
        sweep = lidar_sweep(world, float(t), g_velo, cfg.azimuth_steps, cfg.max_range, cfg.intensity_noise,
                            rng, KR.HDL64_ELEVATIONS_DEG)
        scan = np.empty((sweep.points.shape[0], 4), dtype=np.float32)
        scan[:, :3] = sweep.points[:, :3]
        scan[:, 3] = sweep.points[:, 3] / np.float32(255.0)
        write_scan(seq_dir / "velodyne" / f"{name}.bin", scan)
        write_label(seq_dir / "labels" / f"{name}.label", *raw_labels(world, sweep))
        truth = {}
        for cam, (k, velo_from_cam) in cameras.items():
            pose = g_velo @ velo_from_cam
            r = render_camera(world, float(t), pose, k, cfg.width, cfg.height)
            write_png(seq_dir / cam / f"{name}.png", r.colour)
            if cfg.write_truth_images:
                write_npz(root / TRUTH_DIR / seq / f"{name}_{cam}_render.npz",
                          object_id=r.object_id, general=r.general, depth=r.depth)
            if cfg.write_truth:
                uv, depth, vis = true_pixels(world, sweep, float(t), float(t), pose, k, cfg.width, cfg.height)
                truth.update({f"uv_{cam}": uv, f"depth_{cam}": depth, f"visible_{cam}": vis})
        if cfg.write_truth:
            write_npz(root / TRUTH_DIR / seq / f"{name}.npz", points_global=sweep.points_global,
                      object_id=point_object_ids(sweep), general=sweep.general, **truth)
        counts[(seq, name)] = int(scan.shape[0])
    write_calib(seq_dir / "calib.txt", calib)
    write_poses(seq_dir / "poses.txt", np.stack(poses))
    write_times(seq_dir / "times.txt", times)
    return counts


def generate_semantickitti(cfg: KittiSynthConfig, out_root: Path, overwrite: bool = False) -> KittiSynthSummary:
    """Generate a SemanticKITTI-layout dataset and its truth (see the module docstring for the layout).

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
    prepare_output(out_root, MARKER, "generate_semantickitti", overwrite,
                   lambda previous: ("sequences", TRUTH_DIR, MARKER))
    manifest = {"generator": "lcps_prep.synth.kitti", "status": "incomplete", "config": asdict(cfg)}
    (out_root / MARKER).write_text(json.dumps(manifest, indent=1) + "\n")
    seeds = np.random.default_rng(cfg.seed).integers(0, 2**63, size=len(cfg.sequences))
    counts: dict = {}
    for seq, seed in zip(cfg.sequences, seeds):
        counts.update(_sequence(cfg, out_root, seq, np.random.default_rng(seed)))
    manifest["status"] = "complete"
    (out_root / MARKER).write_text(json.dumps(manifest, indent=1) + "\n")
    return KittiSynthSummary(out_root=out_root, sequences=tuple(cfg.sequences), n_points=counts,
                             seconds=time.perf_counter() - started)


def load_kitti_truth(out_root: Path, sequence: str, scan: str) -> dict:
    """The truth arrays of one scan (keys in the module docstring); scan like "000000"."""
    path = Path(out_root) / TRUTH_DIR / sequence / f"{scan}.npz"
    if not path.is_file():
        raise FileNotFoundError(f"No synth truth file {path}; was {out_root} written by generate_semantickitti "
                                f"with write_truth=True?")
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def load_kitti_render(out_root: Path, sequence: str, scan: str, camera: str) -> dict:
    """The object_id / general / depth images of one scan's camera ("image_2" / "image_3")."""
    path = Path(out_root) / TRUTH_DIR / sequence / f"{scan}_{camera}_render.npz"
    if not path.is_file():
        raise FileNotFoundError(f"No synth render truth {path}; generate with write_truth_images=True.")
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}
