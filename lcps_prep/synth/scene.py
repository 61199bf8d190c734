"""Generation of one scene: sensors, files, records and truth."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lcps_prep.geometry import transform_matrix
from lcps_prep.synth import rig
from lcps_prep.synth.camera import render_camera
from lcps_prep.synth.config import SynthConfig
from lcps_prep.synth.files import write_jpeg, write_npz, write_points
from lcps_prep.synth.lidar import Sweep, lidar_sweep, panoptic_labels
from lcps_prep.synth.path import EgoPath, yaw_quaternion
from lcps_prep.synth.tables import Tables, attribute_token, new_token
from lcps_prep.synth.truth import TRUTH_DIR, point_object_ids, true_pixels
from lcps_prep.synth.world import CYLINDER, World, build_world

BASE_TIMESTAMP_US = 1532402927647951
SCENE_SPACING_US = 100_000_000


@dataclass(frozen=True)
class SceneResult:
    """What one scene contributed (for the summary)."""

    lidar_tokens: tuple[str, ...]
    sample_tokens: tuple[str, ...]
    n_points: int


class SceneWriter:
    """Writes one scene into out_root and its records into the shared Tables."""

    def __init__(self, cfg: SynthConfig, out_root: Path, tables: Tables, map_token: str,
                 index: int, name: str, rng: np.random.Generator, token_rng: np.random.Generator):
        self.cfg, self.root, self.tab, self.rng, self.tok = cfg, out_root, tables, rng, token_rng
        self.name, self.map_token = name, map_token
        self.start_us = BASE_TIMESTAMP_US + index * SCENE_SPACING_US
        self.logfile = f"synth-s{cfg.seed}-{name}"
        duration = (cfg.keyframes_per_scene - 1) * rig.KEYFRAME_PERIOD_US / 1e6
        start = (float(rng.uniform(200, 1800)), float(rng.uniform(200, 1800)))
        self.path = EgoPath(start, float(rng.uniform(-np.pi, np.pi)), cfg.ego_speed, cfg.yaw_rate)
        self.world: World = build_world(self.path, duration, cfg.n_moving, cfg.n_far, rng, cfg.n_twins)
        self.times = rig.sensor_times(self.start_us, cfg.keyframes_per_scene, cfg.lidar_sweeps, cfg.camera_sweeps)

    def seconds(self, ts: int) -> float:
        """Scene time in seconds of a timestamp in microseconds."""
        return (int(ts) - self.start_us) / 1e6

    def global_from_ego(self, ts: int) -> tuple[np.ndarray, list, list]:
        """(4, 4) ego pose at ts (built from the very numbers written to ego_pose) and its record values."""
        pos, yaw = self.path.ego_pose(self.seconds(ts))
        trans, quat = [float(v) for v in pos], yaw_quaternion(yaw)
        return transform_matrix(trans, quat, where="synth ego pose"), trans, quat

    def run(self) -> SceneResult:
        cfg, tab = self.cfg, self.tab
        log = tab.add("log", token=new_token(self.tok), logfile=self.logfile, vehicle="synth",
                      date_captured="2018-07-24", location="synth-town")
        self.tab.rows["map"][0]["log_tokens"].append(log["token"])
        scene = tab.add("scene", token=new_token(self.tok), log_token=log["token"],
                        nbr_samples=cfg.keyframes_per_scene, name=self.name,
                        description=f"Generated street scene (seed {cfg.seed}).",
                        first_sample_token="", last_sample_token="")
        calib = {}
        for ch in (rig.LIDAR_CHANNEL,) + rig.CAMERA_CHANNELS:
            trans, rot, _ = rig.CALIBRATION[ch]
            k = [] if ch == rig.LIDAR_CHANNEL else rig.scaled_intrinsic(ch, cfg.width, cfg.height).tolist()
            calib[ch] = tab.add("calibrated_sensor", token=new_token(self.tok), sensor_token=rig.SENSOR_TOKENS[ch],
                                translation=list(trans), rotation=list(rot), camera_intrinsic=k)
        key_lidar = self.times.lidar[self.times.lidar_is_key]
        samples = [tab.add("sample", token=new_token(self.tok), timestamp=int(ts), scene_token=scene["token"],
                           prev="", next="") for ts in key_lidar]
        tab.link_chain("sample", samples)
        scene["first_sample_token"], scene["last_sample_token"] = samples[0]["token"], samples[-1]["token"]
        sweeps, lidar_sd = self._lidar(calib, samples, key_lidar)
        truth = self._cameras(calib, samples, key_lidar, sweeps)
        for j, (sweep, sd) in enumerate(zip(sweeps, lidar_sd)):
            centre, yaw = self.world.state(self.seconds(key_lidar[j]))
            g, _, _ = self.global_from_ego(key_lidar[j])
            write_npz(self.root / TRUTH_DIR / f"{sd['token']}.npz", points_global=sweep.points_global,
                      object_centre=centre, object_yaw=yaw, object_general=self.world.cls,
                      object_instance=self.world.instance, object_moving=self.world.moving,
                      lidar_origin=(g @ rig.ego_from_sensor(rig.LIDAR_CHANNEL))[:3, 3],
                      object_id=point_object_ids(sweep), general=sweep.general,
                      moving=(sweep.prim >= 0) & self.world.moving[np.maximum(sweep.prim, 0)],
                      channels=np.array(rig.CAMERA_CHANNELS), **truth[j])
        self._annotations(samples, key_lidar, sweeps)
        return SceneResult(tuple(sd["token"] for sd in lidar_sd), tuple(s["token"] for s in samples),
                           int(sum(s.points.shape[0] for s in sweeps)))

    def _sample_data(self, ch: str, ts: int, is_key: bool, calib: dict, samples: list, key_ts: np.ndarray,
                     ext: str, fileformat: str, width: int, height: int) -> dict:
        token = new_token(self.tok)
        _, trans, quat = self.global_from_ego(ts)
        self.tab.add("ego_pose", token=token, timestamp=int(ts), rotation=quat, translation=trans)
        nearest = int(np.argmin(np.abs(key_ts - ts)))
        folder = "samples" if is_key else "sweeps"
        return self.tab.add("sample_data", token=token, sample_token=samples[nearest]["token"],
                            ego_pose_token=token, calibrated_sensor_token=calib[ch]["token"],
                            timestamp=int(ts), fileformat=fileformat, is_key_frame=bool(is_key),
                            height=height, width=width,
                            filename=f"{folder}/{ch}/{self.logfile}__{ch}__{int(ts)}.{ext}", prev="", next="")

    def _lidar(self, calib: dict, samples: list, key_ts: np.ndarray) -> tuple[list[Sweep], list[dict]]:
        cfg, ch = self.cfg, rig.LIDAR_CHANNEL
        ego_from_lidar = rig.ego_from_sensor(ch)
        chain, sweeps, key_sd = [], [], []
        version = cfg.version
        for ts, is_key in zip(self.times.lidar, self.times.lidar_is_key):
            sd = self._sample_data(ch, ts, is_key, calib, samples, key_ts, "pcd.bin", "pcd", 0, 0)
            chain.append(sd)
            g, _, _ = self.global_from_ego(ts)
            sweep = lidar_sweep(self.world, self.seconds(ts), g @ ego_from_lidar, cfg.azimuth_steps,
                                cfg.max_range, cfg.intensity_noise, self.rng)
            write_points(self.root / sd["filename"], sweep.points)
            if is_key:
                sweeps.append(sweep)
                key_sd.append(sd)
                seg = f"lidarseg/{version}/{sd['token']}_lidarseg.bin"
                (self.root / seg).parent.mkdir(parents=True, exist_ok=True)
                (self.root / seg).write_bytes(sweep.general.astype(np.uint8).tobytes())
                pan = f"panoptic/{version}/{sd['token']}_panoptic.npz"
                write_npz(self.root / pan, data=panoptic_labels(self.world, sweep))
                self.tab.add("lidarseg", token=sd["token"], sample_data_token=sd["token"], filename=seg)
                self.tab.add("panoptic", token=sd["token"], sample_data_token=sd["token"], filename=pan)
        self.tab.link_chain("sample_data", chain)
        return sweeps, key_sd

    def _cameras(self, calib: dict, samples: list, key_ts: np.ndarray, sweeps: list[Sweep]) -> list[dict]:
        cfg = self.cfg
        truth = [dict() for _ in sweeps]
        for ch in rig.CAMERA_CHANNELS:
            k = rig.scaled_intrinsic(ch, cfg.width, cfg.height)
            ego_from_cam = rig.ego_from_sensor(ch)
            chain, j = [], 0
            for ts, is_key in zip(self.times.camera[ch], self.times.camera_is_key[ch]):
                sd = self._sample_data(ch, ts, is_key, calib, samples, key_ts, "jpg", "jpg", cfg.width, cfg.height)
                chain.append(sd)
                g, _, _ = self.global_from_ego(ts)
                r = render_camera(self.world, self.seconds(ts), g @ ego_from_cam, k, cfg.width, cfg.height)
                write_jpeg(self.root / sd["filename"], r.colour, cfg.jpeg_quality)
                if not is_key:
                    continue
                if cfg.write_truth_images:
                    write_npz(self.root / TRUTH_DIR / f"{sd['token']}_render.npz",
                              object_id=r.object_id, general=r.general, depth=r.depth)
                uv, depth, vis = true_pixels(self.world, sweeps[j], self.seconds(key_ts[j]), self.seconds(ts),
                                             g @ ego_from_cam, k, cfg.width, cfg.height)
                truth[j].update({f"uv_{ch}": uv, f"depth_{ch}": depth, f"visible_{ch}": vis,
                                 f"cam_token_{ch}": np.array(sd["token"])})
                j += 1
            self.tab.link_chain("sample_data", chain)
        return truth

    def _annotations(self, samples: list, key_ts: np.ndarray, sweeps: list[Sweep]) -> None:
        w, tab = self.world, self.tab
        cat = {int(r["index"]): r["token"] for r in tab.rows["category"]}
        per_instance: dict[int, list[dict]] = {}
        for sample, ts, sweep in zip(samples, key_ts, sweeps):
            counts = np.bincount(sweep.prim[sweep.prim >= 0], minlength=w.size)
            centre, yaw = w.state(self.seconds(ts))
            for k in np.flatnonzero((w.instance > 0) & (counts > 0)):
                half = w.half[k]
                ann = tab.add("sample_annotation", token=new_token(self.tok), sample_token=sample["token"],
                              instance_token="", visibility_token="4",
                              attribute_tokens=attribute_token(int(w.cls[k]), bool(w.moving[k])),
                              translation=[float(v) for v in centre[k]],
                              size=[float(2 * half[1]), float(2 * half[0]), float(2 * half[2])],
                              rotation=yaw_quaternion(0.0 if w.kind[k] == CYLINDER else float(yaw[k])),
                              prev="", next="", num_lidar_pts=int(counts[k]), num_radar_pts=0)
                per_instance.setdefault(int(k), []).append(ann)
        for k, anns in per_instance.items():
            inst = tab.add("instance", token=new_token(self.tok), category_token=cat[int(w.cls[k])],
                           nbr_annotations=len(anns), first_annotation_token=anns[0]["token"],
                           last_annotation_token=anns[-1]["token"])
            for ann in anns:
                ann["instance_token"] = inst["token"]
            tab.link_chain("sample_annotation", anns)
