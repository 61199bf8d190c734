"""nuScenes metadata of any size around one real keyframe, and an emulation of the devkit's table load.

``write_metadata`` writes a version folder with the real schema and the real file layout
(``json.dump(..., indent=1)`` style, as the release): ``scenes`` scenes of ``samples_per_scene``
samples, each sample with 12 keyframes (LIDAR_TOP, six cameras, five radars), ``sweeps_per_sample``
non-key sample_data records, one ego pose per sample_data record, ``annotations_per_sample``
annotations, and lidarseg / panoptic records. Every LIDAR_TOP and camera file name points at the
real keyframe (``samples/`` is a link to the real one; the label files are written once, from that
keyframe's point count), and every keyframe reuses its real calibration and ego poses, so prepping
a generated scene does the real work per frame. The defaults are v1.0-trainval's counts: 850 scenes,
34,000 samples, 2.62 M sample_data and ego_pose records, 1.16 M annotations.

``devkit_load`` does what ``nuscenes.NuScenes(version, dataroot)`` does before it can answer a
query, without depending on the devkit: ``json.load`` of every table, then its reverse index
(token -> position per table, the category / sensor short-cuts, each sample's data and anns).

    python benchmarks/nuscenes_meta.py --out /tmp/trainval --scenes 850      # write
    python benchmarks/nuscenes_meta.py --out /tmp/trainval --devkit-load     # time the emulated load
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_REAL = Path(os.environ.get("LCPS_REALDATA", REPO.parent / "shared" / "realdata")) / "nuscenes"
VERSION = "v1.0-trainval"
RADARS = ("RADAR_FRONT", "RADAR_FRONT_LEFT", "RADAR_FRONT_RIGHT", "RADAR_BACK_LEFT", "RADAR_BACK_RIGHT")
DEVKIT_TABLES = ("category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor", "ego_pose", "log",
                 "scene", "sample", "sample_data", "sample_annotation", "map", "lidarseg", "panoptic")


class _Tokens:
    """Deterministic 32-hex-digit tokens, drawn in blocks."""

    def __init__(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        self._block: list[str] = []

    def __call__(self) -> str:
        if not self._block:
            raw = self._rng.bytes(16 * 65536).hex()
            self._block = [raw[i : i + 32] for i in range(0, len(raw), 32)]
        return self._block.pop()


def _value(v) -> str:
    return json.dumps(v)


class _TableWriter:
    """Writes one table as the release does (a JSON array, indent=1), record by record."""

    def __init__(self, path: Path) -> None:
        self._f = open(path, "w", encoding="utf-8", buffering=1 << 22)
        self._first = True
        self._f.write("[")

    def add(self, fields: dict) -> None:
        body = ",\n".join(f'  "{k}": {_value(v)}' for k, v in fields.items())
        self._f.write(("\n" if self._first else ",\n") + " {\n" + body + "\n }")
        self._first = False

    def close(self) -> None:
        self._f.write("\n]" if not self._first else "]")
        self._f.close()


def _real_keyframe(real_root: Path) -> dict:
    """The real keyframe's per-channel sample_data, calibration and ego pose records."""
    version = next(p for p in sorted(real_root.glob("v1.0-*")) if (p / "sample_data.json").is_file())
    load = lambda name: json.loads((version / f"{name}.json").read_text())  # noqa: E731
    sensors = {r["token"]: r for r in load("sensor")}
    calib = {r["token"]: r for r in load("calibrated_sensor")}
    ego = {r["token"]: r for r in load("ego_pose")}
    out = {}
    for sd in load("sample_data"):
        if not sd["is_key_frame"]:
            continue
        cs = calib[sd["calibrated_sensor_token"]]
        out[sensors[cs["sensor_token"]]["channel"]] = {"sd": sd, "calib": cs, "ego": ego[sd["ego_pose_token"]]}
    return {"channels": out, "sensors": list(sensors.values()), "version_dir": version}


def write_metadata(
    root: Path,
    real_root: Path = DEFAULT_REAL,
    scenes: int = 850,
    samples_per_scene: int = 40,
    sweeps_per_sample: int = 65,
    annotations_per_sample: int = 34,
    seed: int = 0,
) -> Path:
    """Write ``root/v1.0-trainval/*.json`` (and links / label files) around the real keyframe.

    Args:
        root: dataset root to create (``samples`` becomes a link to ``real_root/samples``).
        real_root: a nuScenes root holding the real keyframe (LIDAR_TOP + six cameras).
        scenes: scene count (names: the official train + val scene names, in that order).
        samples_per_scene: samples (keyframes) per scene.
        sweeps_per_sample: non-key sample_data records per sample (LiDAR / camera / radar sweeps).
        annotations_per_sample: sample_annotation records per sample.
        seed: token RNG seed.

    Returns:
        the version folder.
    """
    real = _real_keyframe(real_root)
    channels = real["channels"]
    lidar = channels["LIDAR_TOP"]
    num_points = os.path.getsize(real_root / lidar["sd"]["filename"]) // (5 * 4)
    splits = json.loads((REPO / "lcps_prep" / "nuscenes" / "splits.json").read_text())["splits"]
    names = (splits["train"] + splits["val"])[:scenes]
    if len(names) < scenes:
        raise SystemExit(f"at most {len(names)} scenes (the official train + val names); asked for {scenes}.")
    version_dir = root / VERSION
    version_dir.mkdir(parents=True, exist_ok=True)
    if not (root / "samples").exists():
        os.symlink((real_root / "samples").resolve(), root / "samples")
    tok = _Tokens(seed)
    rng = np.random.default_rng(seed + 1)
    seg_file = f"lidarseg/{VERSION}/generated_lidarseg.bin"
    pan_file = f"panoptic/{VERSION}/generated_panoptic.npz"
    (root / seg_file).parent.mkdir(parents=True, exist_ok=True)
    (root / pan_file).parent.mkdir(parents=True, exist_ok=True)
    general = rng.integers(1, 32, num_points).astype(np.uint8)
    general.tofile(root / seg_file)
    np.savez_compressed(root / pan_file, data=(general.astype(np.uint16) * 1000 + rng.integers(0, 5, num_points)).astype(np.uint16))

    def small(name: str, records: list[dict]) -> None:
        (version_dir / f"{name}.json").write_text(json.dumps(records, indent=1))

    for name in ("category", "attribute", "visibility"):
        small(name, json.loads((real["version_dir"] / f"{name}.json").read_text()))
    categories = [r["token"] for r in json.loads((real["version_dir"] / "category.json").read_text())]
    visibility = [r["token"] for r in json.loads((real["version_dir"] / "visibility.json").read_text())]
    all_channels = ("LIDAR_TOP", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT",
                    "CAM_BACK_RIGHT", *RADARS)
    sensor_of = {s["channel"]: s for s in real["sensors"]}
    for c in all_channels:
        sensor_of.setdefault(c, {"token": tok(), "channel": c, "modality": c.split("_")[0].lower()})
    small("sensor", [sensor_of[c] for c in all_channels])

    logs, maps = [], []
    calib_rows, scene_rows, sample_rows, instance_rows, seg_rows, pan_rows = [], [], [], [], [], []
    sd_w, ego_w, ann_w = (_TableWriter(version_dir / f"{n}.json") for n in ("sample_data", "ego_pose", "sample_annotation"))
    t0 = 1_530_000_000_000_000
    for s_idx, name in enumerate(names):
        if s_idx % 12 == 0:
            logs.append({"token": tok(), "logfile": f"generated-{len(logs)}", "vehicle": "n015",
                         "date_captured": "2018-07-24", "location": "singapore-onenorth"})
        log = logs[-1]
        calib = {}
        for c in all_channels:
            base = channels[c]["calib"] if c in channels else {"translation": [3.4, 0.0, 0.5], "rotation": [1.0, 0.0, 0.0, 0.0],
                                                               "camera_intrinsic": []}
            calib[c] = {"token": tok(), "sensor_token": sensor_of[c]["token"], "translation": base["translation"],
                        "rotation": base["rotation"], "camera_intrinsic": base["camera_intrinsic"]}
            calib_rows.append(calib[c])
        scene_token = tok()
        sample_tokens = [tok() for _ in range(samples_per_scene)]
        instances = [tok() for _ in range(max(1, annotations_per_sample * 2))]
        for inst in instances:
            instance_rows.append({"token": inst, "category_token": categories[int(rng.integers(len(categories)))],
                                  "nbr_annotations": samples_per_scene, "first_annotation_token": "", "last_annotation_token": ""})
        scene_rows.append({"token": scene_token, "log_token": log["token"], "nbr_samples": samples_per_scene, "name": name,
                           "description": "generated around one real keyframe", "first_sample_token": sample_tokens[0],
                           "last_sample_token": sample_tokens[-1]})
        for k, sample_token in enumerate(sample_tokens):
            t = t0 + (s_idx * samples_per_scene + k) * 500_000
            sample_rows.append({"token": sample_token, "timestamp": t, "scene_token": scene_token,
                                "prev": sample_tokens[k - 1] if k else "", "next": sample_tokens[k + 1] if k + 1 < samples_per_scene else ""})
            records = [(c, True) for c in all_channels] + [(all_channels[j % len(all_channels)], False) for j in range(sweeps_per_sample)]
            for j, (c, key) in enumerate(records):
                token = tok()
                real_c = channels.get(c)
                if real_c is not None and key:
                    filename = real_c["sd"]["filename"]
                    width, height, pose = real_c["sd"]["width"], real_c["sd"]["height"], real_c["ego"]
                    fileformat = real_c["sd"]["fileformat"]
                else:
                    folder = "samples" if key else "sweeps"
                    ext = "jpg" if c.startswith("CAM") else ("pcd.bin" if c == "LIDAR_TOP" else "pcd")
                    filename = f"{folder}/{c}/generated__{c}__{t + j}.{ext}"
                    width, height = (1600, 900) if c.startswith("CAM") else (0, 0)
                    pose = lidar["ego"]
                    fileformat = "jpg" if c.startswith("CAM") else "pcd"
                stamp = t + (j if key else 20_000 + j * 1000)
                ego_w.add({"token": token, "timestamp": stamp, "rotation": pose["rotation"], "translation": pose["translation"]})
                sd_w.add({"token": token, "sample_token": sample_token, "ego_pose_token": token,
                          "calibrated_sensor_token": calib[c]["token"], "timestamp": stamp,
                          "fileformat": fileformat, "is_key_frame": key, "height": height, "width": width,
                          "filename": filename, "prev": "", "next": ""})
                if key and c == "LIDAR_TOP":
                    seg_rows.append({"token": token, "sample_data_token": token, "filename": seg_file})
                    pan_rows.append({"token": token, "sample_data_token": token, "filename": pan_file})
            for a in range(annotations_per_sample):
                ann_w.add({"token": tok(), "sample_token": sample_token, "instance_token": instances[a % len(instances)],
                           "visibility_token": visibility[a % len(visibility)], "attribute_tokens": [],
                           "translation": [float(a), 1.0, 0.5], "size": [1.8, 4.5, 1.6], "rotation": [1.0, 0.0, 0.0, 0.0],
                           "prev": "", "next": "", "num_lidar_pts": 10, "num_radar_pts": 1})
    for w in (sd_w, ego_w, ann_w):
        w.close()
    maps.append({"token": tok(), "log_tokens": [r["token"] for r in logs], "category": "semantic_prior",
                 "filename": "maps/generated.png"})
    for name, rows in (("calibrated_sensor", calib_rows), ("scene", scene_rows), ("sample", sample_rows),
                       ("instance", instance_rows), ("log", logs), ("map", maps), ("lidarseg", seg_rows), ("panoptic", pan_rows)):
        small(name, rows)
    return version_dir


def devkit_load(version_dir: Path) -> dict[str, list[dict]]:
    """What ``NuScenes(...)`` does at construction: load every table and build its reverse index.

    Returns:
        table name -> records (decorated as the devkit decorates them).
    """
    tables = {name: json.load(open(version_dir / f"{name}.json")) for name in DEVKIT_TABLES
              if (version_dir / f"{name}.json").is_file()}
    index = {name: {member["token"]: i for i, member in enumerate(records)} for name, records in tables.items()}

    def get(name: str, token: str) -> dict:
        return tables[name][index[name][token]]

    for record in tables["sample_annotation"]:
        inst = get("instance", record["instance_token"])
        record["category_name"] = get("category", inst["category_token"])["name"]
    for record in tables["sample_data"]:
        sensor = get("sensor", get("calibrated_sensor", record["calibrated_sensor_token"])["sensor_token"])
        record["sensor_modality"] = sensor["modality"]
        record["channel"] = sensor["channel"]
    for record in tables["sample"]:
        record["data"] = {}
        record["anns"] = []
    for record in tables["sample_data"]:
        if record["is_key_frame"]:
            get("sample", record["sample_token"])["data"][record["channel"]] = record["token"]
    for record in tables["sample_annotation"]:
        get("sample", record["sample_token"])["anns"].append(record["token"])
    log_to_map = {log: m["token"] for m in tables["map"] for log in m["log_tokens"]}
    for record in tables["log"]:
        record["map_token"] = log_to_map[record["token"]]
    return tables


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="dataset root to write (or to load with --devkit-load).")
    parser.add_argument("--real", type=Path, default=DEFAULT_REAL, help="nuScenes root with the real keyframe.")
    parser.add_argument("--scenes", type=int, default=850)
    parser.add_argument("--samples-per-scene", type=int, default=40)
    parser.add_argument("--sweeps-per-sample", type=int, default=65)
    parser.add_argument("--annotations-per-sample", type=int, default=34)
    parser.add_argument("--devkit-load", action="store_true", help="time the emulated devkit load of --out instead.")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    if args.devkit_load:
        tables = devkit_load(args.out / VERSION)
        print(f"devkit load: {time.perf_counter() - start:.1f} s, {sum(map(len, tables.values()))} records")
    else:
        write_metadata(args.out, args.real, args.scenes, args.samples_per_scene, args.sweeps_per_sample,
                       args.annotations_per_sample)
        print(f"wrote {args.out / VERSION} in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
