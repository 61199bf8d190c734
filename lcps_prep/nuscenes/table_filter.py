"""Pick the records of a large nuScenes table by one string field without decoding the others.

v1.0-trainval's ``sample_data.json`` and ``ego_pose.json`` hold 2.6 M records each (about 2 GB);
prepping one scene needs a few hundred of them. Decoding every record to keep those costs tens of
seconds, so the bytes are searched instead: a compiled pattern ``"<field>": "<value>"`` whose
values form a prefix tree (one pass, about 1.5 s per GB), and only the records around a match are
decoded. The tables hold flat records (no nested objects), so a record is the ``{...}`` around a
match. The file is read in chunks cut at a record end, so memory stays at one chunk.

Anything unexpected (a matched slice that does not decode to a record with that field and value)
raises ``FilterFallback``; the caller then decodes the table record by record as before.
"""

from __future__ import annotations

import json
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
        chunk_bytes: bytes read at a time (memory held is about one chunk).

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
    with open(path, "rb") as fh:
        carry = b""
        while True:
            chunk = fh.read(chunk_bytes)
            data = carry + chunk
            if not chunk:
                end = len(data)
            else:
                end = data.rfind(b"}") + 1  # records are flat: the last '}' closes a record
            for m in pattern.finditer(data, 0, end):
                value = m.group(1)
                if not exact and value not in wanted:
                    continue
                start = data.rfind(b"{", 0, m.start())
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
            if not chunk:
                return
            carry = data[end:]


__all__ = ["TRIE_LIMIT", "FilterFallback", "select_records"]
