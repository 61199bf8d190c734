"""Pick the records of a large nuScenes table by one string field without decoding the others.

v1.0-trainval's ``sample_data.json`` and ``ego_pose.json`` hold 2.6 M records each (about 2 GB);
prepping one scene needs a few hundred of them. Decoding every record to keep those costs tens of
seconds, so the bytes are searched instead: a compiled pattern ``"<field>": "<value>"`` whose
values form a prefix tree (one pass, about 1.5 s per GB), and only the records around a match are
decoded. The tables hold flat records (no nested objects), so a record is the ``{...}`` around a
match. The file is mapped and searched in windows cut at a record end, each released once searched,
so memory stays at about one window.

Anything unexpected (a matched slice that does not decode to a record with that field and value)
raises ``FilterFallback``; the caller then decodes the table record by record as before.
"""

from __future__ import annotations

import json
import mmap
import re
from collections.abc import Iterable, Iterator
from pathlib import Path

TRIE_LIMIT = 4096
"""Above this many values one capture pattern plus a set look-up beats a prefix-tree pattern
(whose compile time grows with the values)."""


class FilterFallback(Exception):
    """The byte search met a layout it does not handle; decode the table record by record instead."""


def _trie(words: set[bytes]) -> bytes:
    """A regex alternation of ``words`` as a prefix tree (one branch test per character level)."""
    if len(words) == 1:  # the rest of a word no other shares: a literal
        return re.escape(next(iter(words)))
    groups: dict[bytes, set[bytes]] = {}
    for w in words:
        groups.setdefault(w[:1], set()).add(w[1:])
    alternatives = []
    for head, tails in sorted(groups.items()):
        if head == b"":
            alternatives.append(b"")
            continue
        alternatives.append(re.escape(head) + _trie(tails))
    return alternatives[0] if len(alternatives) == 1 else b"(?:" + b"|".join(alternatives) + b")"


def _pattern(field: str, values: set[bytes]) -> tuple[re.Pattern[bytes], bool]:
    """(pattern, exact): exact patterns match only the wanted values; others capture every value."""
    key = re.escape(json.dumps(field).encode()) + rb"\s*:\s*\""
    if len(values) <= TRIE_LIMIT:
        return re.compile(key + rb"(" + _trie(values) + rb")\""), True
    return re.compile(key + rb"([^\"\\]*)\""), False


def select_records(path: Path, field: str, values: Iterable[str], chunk_bytes: int = 1 << 24) -> Iterator[dict]:
    """Yield, in file order, the records of a JSON array of flat objects whose string ``field`` is in ``values``.

    Args:
        path: a ``.json`` table holding one array of flat objects.
        field: a string-valued field, e.g. "sample_token" or "token".
        values: the wanted values (tokens are plain hex; any string without quotes or backslashes).
        chunk_bytes: bytes searched at a time (memory held is about one window).

    Yields:
        dict per matching record, fully decoded.

    Raises:
        FilterFallback: a value holds a quote or backslash, or a match is not inside a flat record.
    """
    wanted = {v.encode() for v in values}
    if not wanted:
        return
    if any(b'"' in v or b"\\" in v for v in wanted):
        raise FilterFallback(f"{path}: values with quotes or backslashes")
    pattern, exact = _pattern(field, wanted)
    size = path.stat().st_size
    if size == 0:
        return
    with open(path, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as data:
        # Searched in place (no copy into Python bytes); each window is dropped from this process's
        # resident pages once searched, so memory stays at about one window.
        pos = 0
        while pos < size:
            end = size if pos + chunk_bytes >= size else data.rfind(b"}", pos, pos + chunk_bytes) + 1
            if end <= pos:  # no record end in the window: widen it
                end = data.find(b"}", pos + chunk_bytes) + 1 or size
            for m in pattern.finditer(data, pos, end):
                value = m.group(1)
                if not exact and value not in wanted:
                    continue
                start = data.rfind(b"{", pos, m.start())
                stop = data.find(b"}", m.end(), end)
                if start < 0 or stop < 0:
                    raise FilterFallback(f"{path}: a match at byte {m.start()} is not inside a record")
                try:
                    record = json.loads(data[start : stop + 1])
                except ValueError:
                    raise FilterFallback(f"{path}: the record around byte {m.start()} is not a flat object") from None
                if not isinstance(record, dict) or record.get(field) != value.decode():
                    raise FilterFallback(f"{path}: the record around byte {m.start()} does not hold the match")
                yield record
            _drop(data, pos, end)
            pos = end


def _drop(data: mmap.mmap, start: int, end: int) -> None:
    """Release the searched pages of a read-only file mapping (they stay in the OS file cache)."""
    page = mmap.PAGESIZE
    first, last = (start // page) * page, (end // page) * page
    if last > first and hasattr(mmap, "MADV_DONTNEED"):
        data.madvise(mmap.MADV_DONTNEED, first, last - first)


__all__ = ["TRIE_LIMIT", "FilterFallback", "select_records"]
