"""lcps_prep.arrow_arrays: the same arrays (and Parquet bytes) as pa.array, without pyarrow's pandas probe."""

from __future__ import annotations

import io
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from lcps_prep import arrow_arrays

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("dtype", [np.int8, np.int32, np.int64, np.uint8, np.uint16, np.uint32, np.float32, np.float64])
def test_numeric_equals_pa_array(dtype) -> None:
    values = (np.arange(-3, 7) * 3).astype(dtype)
    got = arrow_arrays.numeric(values)
    assert got.equals(pa.array(values)) and got.null_count == 0 and got.buffers()[0] is None
    strided = np.arange(12, dtype=dtype).reshape(4, 3)[:, 1]  # a column of a row-major array
    assert arrow_arrays.numeric(strided).to_pylist() == [1, 4, 7, 10]


def test_strings_runs_binaries_and_fixed_lists() -> None:
    assert arrow_arrays.runs(["ab", "", "é"], [2, 3, 1]).equals(pa.array(["ab", "ab", "", "", "", "é"]))
    assert arrow_arrays.runs(["x"], [0]).equals(pa.array([], pa.string()))
    assert arrow_arrays.strings(["CAM_FRONT", "CAM_BACK"]).equals(pa.array(["CAM_FRONT", "CAM_BACK"]))
    assert arrow_arrays.binaries([b"\xff\xd8", b"", b"abc"]).equals(pa.array([b"\xff\xd8", b"", b"abc"], pa.binary()))
    rows = np.arange(18, dtype=np.float64).reshape(2, 9)
    assert arrow_arrays.fixed_lists(rows).equals(pa.array(rows.tolist(), pa.list_(pa.float64(), 9)))
    assert len(arrow_arrays.fixed_lists(np.zeros((0, 16)))) == 0


def test_bad_input_is_named() -> None:
    with pytest.raises(TypeError, match=r"1-D array.*float64 \(2, 2\)"):
        arrow_arrays.numeric(np.zeros((2, 2)))
    with pytest.raises(TypeError, match="1-D array.*bool"):
        arrow_arrays.numeric(np.zeros(2, dtype=bool))
    with pytest.raises(TypeError, match=r"\(R, K\) array"):
        arrow_arrays.fixed_lists(np.zeros(3))


def test_parquet_bytes_equal_those_of_pa_array() -> None:
    schema = pa.schema([pa.field("token", pa.string(), nullable=False), pa.field("k", pa.list_(pa.float64(), 9), nullable=False),
                        pa.field("x", pa.float32(), nullable=False), pa.field("image", pa.binary(), nullable=False)])
    rows = np.random.default_rng(0).normal(size=(3, 9))
    x = np.float32([1.5, -2.0, 3.25])
    ours = pa.Table.from_arrays([arrow_arrays.runs(["t"], [3]), arrow_arrays.fixed_lists(rows), arrow_arrays.numeric(x),
                                 arrow_arrays.binaries([b"a", b"bc", b""])], schema=schema)
    theirs = pa.Table.from_pylist([{"token": "t", "k": r.tolist(), "x": float(v), "image": b}
                                   for r, v, b in zip(rows, x, [b"a", b"bc", b""])], schema=schema)

    def parquet(table: pa.Table) -> bytes:
        buf = io.BytesIO()
        pq.write_table(table, buf, compression="zstd", use_dictionary=["token"], write_page_checksum=True)
        return buf.getvalue()

    assert parquet(ours) == parquet(theirs)


def test_building_and_writing_a_frame_never_imports_pandas(tmp_path: Path) -> None:
    pytest.importorskip("pandas")  # without pandas installed there is nothing to avoid
    code = (
        "import sys, numpy as np, pyarrow as pa\n"
        "from lcps_prep import arrow_arrays\n"
        "from lcps_prep.shard_writer import ParquetStream, _frames_table\n"
        "from schemas.tables import frames_schema\n"
        "row = dict(lidar_token='t', sample_token='s', scene_name='scene-0061', frame_index=0, timestamp=1, num_points=2,\n"
        "           num_pairs=1, num_cameras=6, global_from_lidar=[0.0] * 16, shard='part-00000', row_group=0)\n"
        f"stream = ParquetStream(__import__('pathlib').Path({str(tmp_path / 'f.parquet')!r}), frames_schema)\n"
        "stream.write(_frames_table(row))\n"
        "stream.close()\n"
        "assert 'pandas' not in sys.modules, 'pandas was imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)
