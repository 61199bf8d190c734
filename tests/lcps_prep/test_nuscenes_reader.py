"""NuScenesReader on tiny fake datasets and on broken copies of the real tables."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from lcps_prep.errors import PrepError
from lcps_prep.nuscenes import CAMERAS, NuScenesReader, decode_image, load_splits
from lcps_prep.nuscenes.json_stream import iter_json_records

THREE_SCENES = (("scene-0103", 2), ("scene-0061", 3), ("scene-0553", 1))  # mini_val, mini_train, mini_train
REAL_LIDAR = "9d9bf11fb0e144c8b446d54a8a00184f"


def edit_table(root: Path, name: str, edit: Callable[[list[dict]], None], version: str = "v1.0-mini") -> None:
    path = root / version / f"{name}.json"
    rows = json.loads(path.read_text())
    edit(rows)
    path.write_text(json.dumps(rows))


def set_field(token: str, field: str, value) -> Callable[[list[dict]], None]:
    def edit(rows: list[dict]) -> None:
        hits = [r for r in rows if r["token"] == token]
        assert len(hits) == 1, token
        hits[0][field] = value
    return edit


@pytest.fixture
def real_copy(tmp_path: Path, nuscenes_realdata: Path) -> Path:
    """A writable copy of the real v1.0-mini tables and sample files (file contents only, no modes)."""
    dst = tmp_path / "nuscenes"
    for sub in ("v1.0-mini", "samples"):
        for src in sorted((nuscenes_realdata / sub).rglob("*")):
            if src.is_file():
                out = dst / src.relative_to(nuscenes_realdata)
                out.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(src, out)
    return dst


# --- scene selection and keyframes ------------------------------------------------------------

def test_splits_package_data():
    splits = load_splits()
    assert {k: len(v) for k, v in splits.items()} == {"train": 700, "val": 150, "test": 150, "mini_train": 8, "mini_val": 2}
    assert "scene-0061" in splits["mini_train"] and "scene-0103" in splits["mini_val"]


def test_select_scenes_keeps_table_order(fake_nuscenes):
    reader = NuScenesReader(fake_nuscenes(scenes=THREE_SCENES), "v1.0-mini")
    assert reader.select_scenes() == ["scene-0103", "scene-0061", "scene-0553"]
    assert reader.select_scenes("mini_train", allow_partial=True) == ["scene-0061", "scene-0553"]
    with pytest.raises(PrepError, match="split 'mini_train' has 8 scenes but 6 of them are not in this dataset"):
        reader.select_scenes("mini_train")  # a partial split is refused unless asked for
    assert reader.select_scenes("mini_val", allow_partial=True) == ["scene-0103"]
    assert reader.select_scenes(scenes=["scene-0553", "scene-0061"]) == ["scene-0061", "scene-0553"]
    assert reader.select_scenes("mini_train", ["scene-0553"]) == ["scene-0553"]
    assert reader.cameras == CAMERAS


def test_select_scenes_errors(fake_nuscenes):
    reader = NuScenesReader(fake_nuscenes(scenes=THREE_SCENES), "v1.0-mini")
    with pytest.raises(PrepError, match="scene-9999") as info:
        reader.select_scenes(scenes=["scene-0061", "scene-9999"])
    assert "scene-0103" in str(info.value)  # lists what exists
    with pytest.raises(PrepError, match="'test' selects none"):
        reader.select_scenes("test")
    with pytest.raises(PrepError, match="mini_train"):
        reader.select_scenes("bogus")
    with pytest.raises(PrepError, match="not in split 'mini_train'"):
        reader.select_scenes("mini_train", ["scene-0103"])


def test_keyframes_follow_the_chain_in_given_scene_order(fake_nuscenes):
    reader = NuScenesReader(fake_nuscenes(scenes=THREE_SCENES), "v1.0-mini")
    refs = reader.keyframes(["scene-0061", "scene-0103"])
    # sample.json is written in reverse time order: the order here comes from the next links.
    assert [r.lidar_token for r in refs] == [
        "scene-0061-s0-LIDAR_TOP", "scene-0061-s1-LIDAR_TOP", "scene-0061-s2-LIDAR_TOP",
        "scene-0103-s0-LIDAR_TOP", "scene-0103-s1-LIDAR_TOP",
    ]
    assert [r.scene_name for r in refs] == ["scene-0061"] * 3 + ["scene-0103"] * 2


def test_load_frame_with_labels(fake_nuscenes):
    root = fake_nuscenes(num_points=40)
    reader = NuScenesReader(root, "v1.0-mini")
    assert reader.has_labels and reader.has_lidarseg and reader.has_panoptic
    frame = reader.load_frame("scene-0061-s1-LIDAR_TOP")
    raw = np.fromfile(root / "samples/LIDAR_TOP/scene-0061-s1-LIDAR_TOP.pcd.bin", dtype=np.float32).reshape(-1, 5)
    np.testing.assert_array_equal(frame.points, raw)
    assert frame.points.dtype == np.float32 and frame.scene_name == "scene-0061"
    assert frame.sample_token == "scene-0061-s1"
    assert frame.lidarseg.dtype == np.uint8 and frame.lidarseg.shape == (40,)
    assert frame.panoptic.dtype == np.uint16 and frame.panoptic.shape == (40,)
    np.testing.assert_array_equal(frame.panoptic // 1000, frame.lidarseg)
    assert tuple(c.channel for c in frame.cameras) == CAMERAS
    assert [c.token for c in frame.cameras] == [f"scene-0061-s1-{c}" for c in CAMERAS]
    # Each sensor's own ego pose: fake x = 10 * scene + 5 * sample + 1e-6 * (t_sensor - t_sample) metres.
    np.testing.assert_allclose(frame.global_from_ego[:3, 3], [15.0, 0.0, 0.0])
    for idx, cam in enumerate(frame.cameras, start=1):
        assert cam.timestamp == frame.timestamp - 5_000 * idx
        np.testing.assert_allclose(cam.global_from_ego[0, 3], 15.0 - 0.005 * idx, atol=1e-12)
        assert cam.intrinsics.shape == (3, 3) and cam.image_path.is_file()
        assert decode_image(cam.image_path, cam.width, cam.height).shape == (cam.height, cam.width, 3)


def test_no_label_tables_give_none(fake_nuscenes):
    reader = NuScenesReader(fake_nuscenes(labels=False), "v1.0-mini")
    assert not reader.has_labels
    frame = reader.load_frame("scene-0103-s0-LIDAR_TOP")
    assert frame.lidarseg is None and frame.panoptic is None


def test_load_frame_rejects_other_tokens(fake_nuscenes):
    reader = NuScenesReader(fake_nuscenes(), "v1.0-mini")
    with pytest.raises(PrepError, match="is a CAM_FRONT keyframe"):
        reader.load_frame("scene-0103-s0-CAM_FRONT")
    with pytest.raises(PrepError, match=r"sample_data\.json: token 'scene-0103-s0-LIDAR_TOP-sweep'"):
        reader.load_frame("scene-0103-s0-LIDAR_TOP-sweep")


# --- streaming JSON ---------------------------------------------------------------------------

def test_json_stream_matches_json_load_across_chunk_boundaries(nuscenes_realdata: Path):
    path = nuscenes_realdata / "v1.0-mini" / "sample_data.json"
    expected = json.loads(path.read_text())
    for chunk in (7, 64, 1 << 20):
        assert list(iter_json_records(path, chunk_chars=chunk)) == expected


@pytest.mark.parametrize("text, fragment", [
    ('{"token": "a"}', "does not start with '\\['"),
    ('[{"token": "a"}, 3]', "element of type int"),
    ('[{"token": "a"} {"token": "b"}]', "unexpected character"),
    ('[{"token": "a"}, {"tok', "invalid JSON"),
    ('[{"token": "a"}', "not closed"),
])
def test_json_stream_errors(tmp_path: Path, text: str, fragment: str):
    path = tmp_path / "sample.json"
    path.write_text(text)
    with pytest.raises(PrepError, match=fragment) as info:
        list(iter_json_records(path, chunk_chars=5))
    assert str(path) in str(info.value)


# --- clear errors on broken datasets ------------------------------------------------------------

def test_missing_version_folder(real_copy: Path):
    with pytest.raises(PrepError, match="v1.0-trainval") as info:
        NuScenesReader(real_copy, "v1.0-trainval")
    assert "v1.0-mini" in str(info.value)


def test_missing_table(real_copy: Path):
    (real_copy / "v1.0-mini" / "ego_pose.json").unlink()
    with pytest.raises(PrepError, match=r"ego_pose\.json"):
        NuScenesReader(real_copy, "v1.0-mini")


def test_damaged_table(real_copy: Path):
    path = real_copy / "v1.0-mini" / "sample.json"
    path.write_text(path.read_text()[:-5])
    with pytest.raises(PrepError, match=r"sample\.json"):
        NuScenesReader(real_copy, "v1.0-mini")


def test_record_missing_a_field(real_copy: Path):
    edit_table(real_copy, "sample", lambda rows: rows[0].pop("scene_token"))
    with pytest.raises(PrepError, match=r"sample\.json: record 'ca9a282c9e77460f8360f564131a8af5' lacks field\(s\) \['scene_token'\]"):
        NuScenesReader(real_copy, "v1.0-mini")


def test_unresolved_ego_pose_token(real_copy: Path):
    edit_table(real_copy, "sample_data", set_field(REAL_LIDAR, "ego_pose_token", "no-such-pose"))
    reader = NuScenesReader(real_copy, "v1.0-mini")
    with pytest.raises(PrepError, match=r"ego_pose\.json: no record with token 'no-such-pose'") as info:
        reader.load_frame(REAL_LIDAR)
    assert REAL_LIDAR in str(info.value)


def test_unresolved_calibrated_sensor_token(real_copy: Path):
    edit_table(real_copy, "sample_data", set_field(REAL_LIDAR, "calibrated_sensor_token", "no-such-calib"))
    reader = NuScenesReader(real_copy, "v1.0-mini")  # sample_data is read for the scenes asked for
    with pytest.raises(PrepError, match=r"calibrated_sensor\.json: no record with token 'no-such-calib'"):
        reader.keyframes(reader.select_scenes())


def test_broken_sample_chain(fake_nuscenes):
    root = fake_nuscenes()
    edit_table(root, "sample", set_field("scene-0061-s1", "next", "lost-sample"))
    reader = NuScenesReader(root, "v1.0-mini")
    with pytest.raises(PrepError, match=r"sample\.json: no record with token 'lost-sample'.*'scene-0061-s1'"):
        reader.keyframes(["scene-0061"])


def test_missing_camera_keyframe(fake_nuscenes):
    root = fake_nuscenes()
    edit_table(root, "sample_data", lambda rows: rows.remove(next(r for r in rows if r["token"] == "scene-0061-s0-CAM_BACK")))
    reader = NuScenesReader(root, "v1.0-mini")
    with pytest.raises(PrepError, match="sample 'scene-0061-s0' has no CAM_BACK keyframe"):
        reader.load_frame("scene-0061-s0-LIDAR_TOP")


def test_point_cloud_size_not_multiple_of_20(real_copy: Path):
    path = next((real_copy / "samples" / "LIDAR_TOP").glob("*.pcd.bin"))
    path.write_bytes(path.read_bytes()[:-3])
    with pytest.raises(PrepError, match="not a positive multiple of 20") as info:
        NuScenesReader(real_copy, "v1.0-mini").load_frame(REAL_LIDAR)
    assert str(path) in str(info.value) and REAL_LIDAR in str(info.value)


def test_missing_camera_image(real_copy: Path):
    path = next((real_copy / "samples" / "CAM_BACK_LEFT").glob("*.jpg"))
    path.unlink()
    with pytest.raises(PrepError, match="image of CAM_BACK_LEFT") as info:
        NuScenesReader(real_copy, "v1.0-mini").load_frame(REAL_LIDAR)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("table, token, rotation, fragment", [
    ("calibrated_sensor", "a183049901c24361a6b0b11b8013137c", [0.0, 0.0, 0.0, 0.0], "zero norm"),
    ("ego_pose", REAL_LIDAR, [float("nan"), 0.0, 0.0, 1.0], "non-finite"),
])
def test_bad_quaternion_names_file_and_token(real_copy: Path, table: str, token: str, rotation, fragment: str):
    edit_table(real_copy, table, set_field(token, "rotation", rotation))
    with pytest.raises(PrepError, match=fragment) as info:
        NuScenesReader(real_copy, "v1.0-mini").load_frame(REAL_LIDAR)
    assert f"{table}.json: {table} '{token}'" in str(info.value)


def _relabel(root: Path, name: str, write: Callable[[Path], None]) -> Path:
    path = root / f"{name}/v1.0-mini/scene-0061-s0-LIDAR_TOP_{name}{'.bin' if name == 'lidarseg' else '.npz'}"
    write(path)
    return path


def test_lidarseg_length_mismatch(fake_nuscenes):
    root = fake_nuscenes(num_points=40)
    path = _relabel(root, "lidarseg", lambda p: np.zeros(39, np.uint8).tofile(p))
    with pytest.raises(PrepError, match="has 39 values, expected one per point \\(40\\)") as info:
        NuScenesReader(root, "v1.0-mini").load_frame("scene-0061-s0-LIDAR_TOP")
    assert str(path) in str(info.value)


def test_panoptic_length_mismatch(fake_nuscenes):
    root = fake_nuscenes(num_points=40)
    path = _relabel(root, "panoptic", lambda p: np.savez(p, data=np.zeros(41, np.uint16)))
    with pytest.raises(PrepError, match="has 41 values") as info:
        NuScenesReader(root, "v1.0-mini").load_frame("scene-0061-s0-LIDAR_TOP")
    assert str(path) in str(info.value)


def test_panoptic_without_data_key(fake_nuscenes):
    root = fake_nuscenes(num_points=40)
    _relabel(root, "panoptic", lambda p: np.savez(p, labels=np.zeros(40, np.uint16)))
    with pytest.raises(PrepError, match="expected key 'data'"):
        NuScenesReader(root, "v1.0-mini").load_frame("scene-0061-s0-LIDAR_TOP")


def test_lidarseg_class_out_of_range(fake_nuscenes):
    root = fake_nuscenes(num_points=40)
    _relabel(root, "lidarseg", lambda p: np.full(40, 32, np.uint8).tofile(p))
    with pytest.raises(PrepError, match="class 32 is outside"):
        NuScenesReader(root, "v1.0-mini").load_frame("scene-0061-s0-LIDAR_TOP")


def test_decode_image_errors(tmp_path: Path):
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"\xff\xd8 not really a jpeg")
    with pytest.raises(PrepError, match="cannot decode") as info:
        decode_image(bad, 1600, 900)
    assert str(bad) in str(info.value)
    small = tmp_path / "small.jpg"
    small.write_bytes(cv2.imencode(".jpg", np.zeros((9, 16, 3), np.uint8))[1].tobytes())
    with pytest.raises(PrepError, match="16x9 pixels but its sample_data record says 1600x900"):
        decode_image(small, 1600, 900)
    with pytest.raises(PrepError, match="not found"):
        decode_image(tmp_path / "absent.jpg")


def test_decode_image_is_rgb(tmp_path: Path):
    bgr = np.zeros((4, 6, 3), np.uint8)
    bgr[..., 0] = 255  # pure blue in OpenCV's BGR order
    path = tmp_path / "blue.png"
    path.write_bytes(cv2.imencode(".png", bgr)[1].tobytes())
    rgb = decode_image(path, 6, 4)
    assert rgb.dtype == np.uint8 and rgb.shape == (4, 6, 3)
    np.testing.assert_array_equal(rgb[0, 0], [0, 0, 255])


def test_label_record_without_sample_data_token_uses_its_token(fake_nuscenes):
    root = fake_nuscenes(num_points=40)
    edit_table(root, "lidarseg", lambda rows: [r.pop("sample_data_token") for r in rows])
    frame = NuScenesReader(root, "v1.0-mini").load_frame("scene-0061-s0-LIDAR_TOP")
    np.testing.assert_array_equal(frame.panoptic // 1000, frame.lidarseg)


def test_keyframe_without_label_record(fake_nuscenes):
    root = fake_nuscenes()
    edit_table(root, "panoptic", lambda rows: rows.remove(next(r for r in rows if r["token"] == "scene-0103-s1-LIDAR_TOP")))
    reader = NuScenesReader(root, "v1.0-mini")
    reader.load_frame("scene-0103-s0-LIDAR_TOP")
    with pytest.raises(PrepError, match=r"panoptic\.json: no record for LIDAR_TOP keyframe 'scene-0103-s1-LIDAR_TOP'"):
        reader.load_frame("scene-0103-s1-LIDAR_TOP")


def test_sample_chain_loop_and_early_end(fake_nuscenes):
    root = fake_nuscenes()
    edit_table(root, "sample", set_field("scene-0061-s2", "next", "scene-0061-s0"))
    with pytest.raises(PrepError, match="loops at 'scene-0061-s0'"):
        NuScenesReader(root, "v1.0-mini").keyframes(["scene-0061"])
    edit_table(root, "sample", set_field("scene-0061-s1", "next", ""))
    with pytest.raises(PrepError, match="ends at 'scene-0061-s1', not at its last_sample_token 'scene-0061-s2'"):
        NuScenesReader(root, "v1.0-mini").keyframes(["scene-0061"])
