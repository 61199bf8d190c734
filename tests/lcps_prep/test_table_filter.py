"""The byte-search record filter of large nuScenes tables (lcps_prep/nuscenes/table_filter.py) and the
reader's per-scene opening built on it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from lcps_prep.nuscenes import NuScenesReader, table_filter
from lcps_prep.nuscenes.table_filter import FilterFallback, select_records
from lcps_prep.nuscenes.tables import load_table

RECORDS = [
    {"token": f"t{i}", "sample_token": f"s{i % 3}", "translation": [float(i), 0.5, -1e-3], "is_key_frame": i % 2 == 0,
     "filename": f"samples/CAM_FRONT/x{i}.jpg", "prev": "", "next": ""}
    for i in range(10)
]


def _write(path: Path, records: list[dict], indent: int | None) -> Path:
    path.write_text(json.dumps(records, indent=indent))
    return path


@pytest.mark.parametrize("indent", [None, 1])
@pytest.mark.parametrize("chunk", [7, 64, 1 << 20])  # chunks cut inside records, and the whole file
def test_select_records_equals_decoding_everything(tmp_path: Path, indent: int | None, chunk: int) -> None:
    path = _write(tmp_path / "sample_data.json", RECORDS, indent)
    got = list(select_records(path, "sample_token", {"s1", "s2"}, chunk_bytes=chunk))
    assert got == [r for r in RECORDS if r["sample_token"] in {"s1", "s2"}]
    assert [r["token"] for r in select_records(path, "token", {"t3", "t0", "nope"}, chunk_bytes=chunk)] == ["t0", "t3"]
    assert list(select_records(path, "token", set(), chunk_bytes=chunk)) == []


def test_many_values_use_the_capture_pattern(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(table_filter, "TRIE_LIMIT", 1)
    path = _write(tmp_path / "t.json", RECORDS, 1)
    # "t1" must not match "t10"-like prefixes; here t1 and t9 exactly
    assert [r["token"] for r in select_records(path, "token", {"t1", "t9"}, chunk_bytes=50)] == ["t1", "t9"]


def test_prefix_values_match_exactly(tmp_path: Path) -> None:
    path = _write(tmp_path / "t.json", [{"token": "ab"}, {"token": "abc"}, {"token": "a"}], None)
    assert [r["token"] for r in select_records(path, "token", {"ab", "a"})] == ["ab", "a"]


def test_nested_records_fall_back_to_full_decoding(tmp_path: Path) -> None:
    records = [{"token": "a", "sample_token": "s", "nested": {"k": 1}}, {"token": "b", "sample_token": "x"}]
    path = _write(tmp_path / "ego_pose.json", records, 1)
    with pytest.raises(FilterFallback):
        list(select_records(path, "sample_token", {"s"}))
    # load_table catches it and decodes the table record by record: same selection
    table = load_table(path, fields=("token", "sample_token"), select=("sample_token", {"s"}))
    assert list(table) == ["a"]


def test_one_scene_is_read_without_decoding_the_others(fake_nuscenes) -> None:
    root = fake_nuscenes(scenes=(("scene-0103", 2), ("scene-0061", 3), ("scene-0553", 1)))
    everything = NuScenesReader(root, "v1.0-mini")
    all_refs = everything.keyframes(everything.select_scenes())
    # damage a record of another scene: reading scene-0061 alone never decodes it
    path = root / "v1.0-mini" / "sample_data.json"
    text = path.read_text()
    assert '"scene-0103-s0-CAM_FRONT"' in text
    path.write_text(text.replace('"scene-0103-s0-CAM_FRONT"', '"scene-0103-s0-CAM_FRONT" 7'))
    reader = NuScenesReader(root, "v1.0-mini")
    refs = reader.keyframes(["scene-0061"])
    assert refs == [r for r in all_refs if r.scene_name == "scene-0061"]
    frame = reader.load_frame(refs[0].lidar_token)
    expected = everything.load_frame(refs[0].lidar_token)
    assert [c.token for c in frame.cameras] == [c.token for c in expected.cameras]
    assert (frame.global_from_ego == expected.global_from_ego).all()
    assert len(reader._sd) == 7 * len(refs)  # the scene's LIDAR_TOP and camera keyframes only
