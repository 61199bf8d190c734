"""Stream the records of a nuScenes JSON table without holding the whole parsed list.

The trainval ``sample_data.json`` and ``ego_pose.json`` hold millions of records, of which prep needs
the keyframes only; parsing record by record lets the caller keep a small subset.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

from lcps_prep.errors import PrepError

_WHITESPACE = " \t\n\r"


def iter_json_records(path: Path, chunk_chars: int = 1 << 24) -> Iterator[dict]:
    """Yield the objects of a file holding one JSON array of objects, in file order.

    Args:
        path: the ``.json`` table.
        chunk_chars: characters read at a time (memory held is about one chunk plus one record).

    Yields:
        dict per array element.

    Raises:
        PrepError: the file is not a JSON array of objects (names the file and character offset).
    """
    decoder = json.JSONDecoder()
    with open(path, encoding="utf-8") as fh:
        buf = ""
        pos = 0
        offset = 0  # characters dropped from the front of buf, for error positions
        eof = False

        def fill() -> bool:
            nonlocal buf, pos, offset, eof
            if eof:
                return False
            chunk = fh.read(chunk_chars)
            if not chunk:
                eof = True
                return False
            buf = buf[pos:] + chunk
            offset += pos
            pos = 0
            return True

        def skip_ws() -> None:
            nonlocal pos
            while True:
                while pos < len(buf) and buf[pos] in _WHITESPACE:
                    pos += 1
                if pos < len(buf) or not fill():
                    return

        def fail(what: str) -> PrepError:
            return PrepError(
                f"{path}: {what} at character {offset + pos}; expected a JSON array of records "
                f"as in the nuScenes release. The file is damaged or truncated: re-extract it."
            )

        fill()
        skip_ws()
        if pos >= len(buf) or buf[pos] != "[":
            raise fail("the file does not start with '['")
        pos += 1
        skip_ws()
        if pos < len(buf) and buf[pos] == "]":
            return
        while True:
            while True:
                try:
                    record, end = decoder.raw_decode(buf, pos)
                    break
                except json.JSONDecodeError as exc:
                    # A record cut by the chunk boundary fails to parse: read on and retry.
                    if not fill():
                        raise fail(f"invalid JSON ({exc.msg})") from None
            if not isinstance(record, dict):
                raise fail(f"an element of type {type(record).__name__} instead of an object")
            pos = end
            yield record
            skip_ws()
            if pos >= len(buf):
                raise fail("the array is not closed with ']'")
            if buf[pos] == "]":
                return
            if buf[pos] != ",":
                raise fail(f"unexpected character {buf[pos]!r} between records")
            pos += 1
            skip_ws()
