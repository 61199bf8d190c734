"""Arrow arrays built straight from numpy buffers, for the shard tables.

``pa.array``, ``pa.scalar`` and ``Table.from_pylist`` probe every input for pandas types, and the
first probe imports pandas when it is installed: about 0.3 s of every ``lcps-prep`` start (a tenth
of a one-scene run). ``Array.from_buffers`` does no probing. The arrays are the same values with the
same (absent) validity bitmaps as ``pa.array`` gives, so the Parquet bytes written from them are the
same.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pyarrow as pa

_NUMERIC = {
    np.dtype(np.int8): pa.int8(), np.dtype(np.int32): pa.int32(), np.dtype(np.int64): pa.int64(),
    np.dtype(np.uint8): pa.uint8(), np.dtype(np.uint16): pa.uint16(), np.dtype(np.uint32): pa.uint32(),
    np.dtype(np.float32): pa.float32(), np.dtype(np.float64): pa.float64(),
}


def numeric(values: np.ndarray) -> pa.Array:
    """A non-null Arrow array of a 1-D numpy array's values (its dtype decides the Arrow type).

    Args:
        values: (N,) int8/int32/int64/uint8/uint16/uint32/float32/float64; copied when not contiguous.

    Returns:
        (N,) Arrow array of the matching type, no validity bitmap.
    """
    values = np.ascontiguousarray(values)
    if values.ndim != 1 or values.dtype not in _NUMERIC:
        raise TypeError(f"numeric(): expected a 1-D array of one of {sorted(str(d) for d in _NUMERIC)}, "
                        f"got {values.dtype} {values.shape}.")
    return pa.Array.from_buffers(_NUMERIC[values.dtype], values.size, [None, pa.py_buffer(values)])


def _from_offsets(type_: pa.DataType, offsets: np.ndarray, data: bytes) -> pa.Array:
    if offsets[-1] != len(data) or len(data) >= 2**31:
        raise ValueError(f"{type_} array: {len(data)} bytes of data do not fit 32-bit offsets ending at {offsets[-1]}.")
    offsets32 = offsets.astype(np.int32)
    return pa.Array.from_buffers(type_, offsets32.size - 1, [None, pa.py_buffer(offsets32), pa.py_buffer(data)])


def _variable(type_: pa.DataType, lengths: np.ndarray, data: bytes) -> pa.Array:
    offsets = np.zeros(lengths.size + 1, dtype=np.int64)
    np.cumsum(lengths, out=offsets[1:])
    return _from_offsets(type_, offsets, data)


def runs(values: Sequence[str], counts: Sequence[int]) -> pa.Array:
    """A string array holding ``values[i]`` ``counts[i]`` times, in order (e.g. one token for every row).

    Returns:
        (sum(counts),) Arrow string array, no nulls.
    """
    encoded = [v.encode("utf-8") for v in values]
    counts = [int(c) for c in counts]
    if any(c < 0 for c in counts) or len(counts) != len(encoded):
        raise ValueError(f"runs(): expected one count >= 0 per value, got {len(counts)} counts {counts[:5]} for {len(encoded)} values.")
    total = sum(counts)
    offsets = np.empty(total + 1, dtype=np.int64)
    offsets[0] = start = row = 0
    # Each run's offsets are an arithmetic sequence: written directly instead of a cumulative sum
    # over a repeated length array (a frame's token column has one run of 35 k rows).
    for e, c in zip(encoded, counts):
        offsets[row + 1 : row + c + 1] = start + len(e) * np.arange(1, c + 1, dtype=np.int64)
        start += len(e) * c
        row += c
    return _from_offsets(pa.string(), offsets, b"".join(e * c for e, c in zip(encoded, counts)))
def strings(values: Sequence[str]) -> pa.Array:
    """(R,) Arrow string array of ``values``, no nulls."""
    encoded = [v.encode("utf-8") for v in values]
    return _variable(pa.string(), np.array([len(e) for e in encoded], dtype=np.int64), b"".join(encoded))


def binaries(values: Sequence[bytes]) -> pa.Array:
    """(R,) Arrow binary array of ``values`` (e.g. JPEG files), no nulls."""
    return _variable(pa.binary(), np.array([len(v) for v in values], dtype=np.int64), b"".join(values))


def fixed_lists(rows: np.ndarray) -> pa.Array:
    """(R,) Arrow ``fixed_size_list<double>[K]`` array from an (R, K) array, values as float64."""
    rows = np.ascontiguousarray(rows, dtype=np.float64)
    if rows.ndim != 2:
        raise TypeError(f"fixed_lists(): expected an (R, K) array, got shape {rows.shape}.")
    return pa.FixedSizeListArray.from_arrays(numeric(rows.reshape(-1)), rows.shape[1])


__all__ = ["numeric", "runs", "strings", "binaries", "fixed_lists"]
