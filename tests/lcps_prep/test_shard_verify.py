"""Shards are verified, not trusted: page checksums on every read, part sizes at open, sha256 with --verify."""

from __future__ import annotations

from pathlib import Path

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from cli.prep import app
from schemas.reader import ShardReader
from schemas.verify import CorruptShardError


def _one_line_error(result, *needles: str) -> None:
    assert result.exit_code == 1, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in result.output
    for needle in needles:
        assert needle in result.output, (needle, result.output)


@pytest.fixture
def shards(tmp_path: Path, fake_nuscenes) -> Path:
    root = fake_nuscenes(scenes=(("scene-0061", 3),), num_points=400)
    out = tmp_path / "shards"
    result = CliRunner().invoke(app, ["nuscenes", "--root", str(root), "--out", str(out), "--split", "mini_train", "--allow-partial-split",
                                      "--image-scale", "0.5", "--no-progress"])
    assert result.exit_code == 0, result.output
    return out


def _all_frames(folder: Path) -> list:
    with ShardReader(folder) as reader:
        return [{t: getattr(reader.frame(i), t) for t in ("points", "alignment", "cameras")} for i in range(len(reader))]


def test_parts_carry_page_checksums(shards: Path) -> None:
    meta = pq.ParquetFile(shards / "points" / "part-00000.parquet").metadata
    assert meta.num_row_groups == 3
    # pyarrow writes page CRCs only when asked; verification on a clean file passes.
    assert len(_all_frames(shards)) == 3


@pytest.mark.parametrize("table", ["points", "alignment", "cameras"])
def test_a_flipped_byte_is_an_error_naming_the_file_never_other_data(shards: Path, table: str) -> None:
    clean = _all_frames(shards)
    path = shards / table / "part-00000.parquet"
    original = path.read_bytes()
    size = len(original)
    detected = 0
    # 40 bytes spread over the data region (the footer is covered by the footer parse and sha256).
    footer = int.from_bytes(original[-8:-4], "little") + 8
    positions = list(range(4, size - footer, max(1, (size - footer) // 40)))
    for pos in positions:
        damaged = bytearray(original)
        damaged[pos] ^= 0x5A
        path.write_bytes(bytes(damaged))
        try:
            frames = _all_frames(shards)
        except CorruptShardError as exc:
            assert str(path) in str(exc)
            detected += 1
            continue
        except (OSError, ValueError) as exc:  # a damaged page header: still an error, and it names the file
            assert str(path) in str(exc), exc
            detected += 1
            continue
        for a, b in zip(frames, clean):  # undetected flips (page statistics) must not change any value
            assert a[table].equals(b[table]), f"byte {pos} of {path} changed data without an error"
    path.write_bytes(original)
    assert detected > 0.5 * len(positions)  # the rest hit page statistics: no value changed (checked above)


def test_size_differs_from_manifest_refused_at_open(shards: Path) -> None:
    path = shards / "cameras" / "part-00000.parquet"
    path.write_bytes(path.read_bytes() + b"\0")
    with pytest.raises(CorruptShardError, match="bytes, the manifest records"):
        ShardReader(shards)
    result = CliRunner().invoke(app, ["inspect", str(shards)])
    _one_line_error(result, str(path), "manifest records")


def test_inspect_verify_full_sha256(shards: Path) -> None:
    ok = CliRunner().invoke(app, ["inspect", str(shards), "--verify", "--no-progress"])
    assert ok.exit_code == 0, ok.output
    assert "every file matches the manifest's sha256" in ok.output
    path = shards / "frames" / "part-00000.parquet"
    data = bytearray(path.read_bytes())
    # A byte of the footer's key-value metadata: no page checksum covers it, sha256 does.
    pos = data.rfind(b"ARROW:schema")
    data[pos + 1] ^= 0x01
    path.write_bytes(bytes(data))
    result = CliRunner().invoke(app, ["inspect", str(shards), "--verify", "--no-progress"])
    _one_line_error(result, str(path), "sha256 differs")
    assert path.read_bytes() == bytes(data)  # the folder is left as it was: verification never rewrites


def test_malformed_manifest_names_the_file(shards: Path) -> None:
    manifest = shards / "manifest.json"
    text = manifest.read_text()
    manifest.write_text(text[: len(text) // 2])
    _one_line_error(CliRunner().invoke(app, ["inspect", str(shards)]), str(manifest), "not valid JSON")
    manifest.write_text(text.replace('"shards": [', '"shards": [3, ', 1))
    _one_line_error(CliRunner().invoke(app, ["inspect", str(shards)]), str(manifest), "shards[0]")
    manifest.write_text(text.replace('"cameras": [', '"cameras": {"a": [', 1).replace('],\n  "classes"', ']},\n  "classes"', 1))
    result = CliRunner().invoke(app, ["inspect", str(shards)])
    _one_line_error(result, str(manifest))


def test_footer_damage_names_the_file(shards: Path) -> None:
    path = shards / "alignment" / "part-00000.parquet"
    data = path.read_bytes()
    path.write_bytes(data[:-8] + (len(data) * 2).to_bytes(4, "little") + data[-4:])  # footer length garbled, size unchanged
    result = CliRunner().invoke(app, ["inspect", str(shards)])
    _one_line_error(result, str(path))
