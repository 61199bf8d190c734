"""The class vocabulary of a shard folder: the typed form of the manifest's ``classes`` block.

Prep writes the block with ``ClassVocabulary.to_manifest_block()``; training, evaluation and export
read it back with ``ClassVocabulary.from_manifest_block(manifest.classes)`` and use its lookups, so
the label contract is decoded in one place.

**The unknown-label rule** (one rule for every stage). A *raw label* is the dataset's own semantic
id as stored in a shard (nuScenes: the general class 0..31 of ``lidarseg`` or ``panoptic // 1000``;
SemanticKITTI: the lower 16 bits of ``raw_label``). A raw label that the vocabulary's raw -> class
map does not list is *unknown*. ``map_raw`` maps every unknown raw label to the ignore class (so it
takes no part in training losses or scores) and counts it: the returned ``MappedLabels`` carries
the number of unknown points and their distinct raw ids, and ``MappedLabels.report(where)`` emits
an ``UnknownLabelWarning`` naming the frame, the count and the ids. Unknown labels are never
dropped or mapped silently. Callers that read files which must only hold listed ids (prediction
files written through ``inverse``) may refuse a non-zero count instead (``MappedLabels.refuse``).

Raw labels the map lists as ignore (nuScenes noise, SemanticKITTI unlabeled / outlier) are *known*:
they map to the ignore class and are not counted.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Mapping
from functools import cached_property
from typing import Any

import numpy as np

LABEL_SOURCES = ("nuscenes", "semantickitti")
"""Datasets whose class blocks this module reads (the block's ``label_source``)."""

_COMMON_KEYS = ("label_source", "names", "ignore_index", "things", "stuff", "min_points")
_SOURCE_KEYS = {"nuscenes": ("general_names", "general_to_challenge"),
                "semantickitti": ("learning_map", "inverse_map")}
_REPORTED_IDS = 8  # distinct unknown ids named in a message


class VocabularyError(ValueError):
    """A manifest class block is malformed (the message names the key)."""


class UnknownLabelWarning(UserWarning):
    """Points carried raw labels the vocabulary does not list; they were mapped to the ignore class."""


@dataclasses.dataclass(frozen=True)
class MappedLabels:
    """Result of ``ClassVocabulary.map_raw``.

    Attributes:
        classes: (N,) int64 class id per point (unknown raw labels -> the ignore class).
        unknown: number of points whose raw label the map does not list.
        unknown_ids: their distinct raw ids, ascending.
        label_source: the vocabulary's dataset (for messages).
        ignore_index: the class the unknown points were given.
    """

    classes: np.ndarray
    unknown: int
    unknown_ids: tuple[int, ...]
    label_source: str
    ignore_index: int

    def message(self, where: str, outcome: str | None = None) -> str:
        """One line naming ``where``, the count, the first distinct ids and ``outcome`` (default: the rule applied)."""
        ids = list(self.unknown_ids[:_REPORTED_IDS]) + (["..."] if len(self.unknown_ids) > _REPORTED_IDS else [])
        outcome = outcome or f"they are mapped to the ignore class {self.ignore_index}."
        return (f"{where}: {self.unknown} point(s) carry raw labels {ids} that the {self.label_source} "
                f"label map does not list; {outcome}")

    def report(self, where: str) -> "MappedLabels":
        """Warn (``UnknownLabelWarning``) when any label was unknown; returns self."""
        if self.unknown:
            warnings.warn(self.message(where), UnknownLabelWarning, stacklevel=2)
        return self

    def refuse(self, where: str, hint: str = "") -> "MappedLabels":
        """Raise ValueError when any label was unknown (for files that must hold listed ids only); returns self."""
        if self.unknown:
            raise ValueError(self.message(where, "refused, not mapped to the ignore class." + (f" {hint}" if hint else "")))
        return self


@dataclasses.dataclass(frozen=True)
class ClassVocabulary:
    """Classes of a dataset and the map from its raw labels (see the module docstring for the rule).

    Attributes:
        label_source: "nuscenes" or "semantickitti".
        names: class names indexed by class id, the ignore class included.
        ignore_index: the ignore class (0 for both datasets).
        things: thing class ids, ascending.
        stuff: stuff class ids, ascending; with ``things`` and the ignore class every id exactly once.
        min_points: segments with fewer points are neither FP nor FN in PQ (nuScenes 15, KITTI 50).
        raw_to_class: (raw id, class id) pairs, ascending raw id: the raw -> class map. nuScenes lists
            every general class 0..31; SemanticKITTI the learning map's raw ids.
        class_to_raw: (class id, raw id) pairs for every class (SemanticKITTI's inverse map, what
            submissions are written with), or None where the dataset has none (nuScenes).
        raw_names: names of the raw ids 0..R-1 (nuScenes general classes), or None.
    """

    label_source: str
    names: tuple[str, ...]
    ignore_index: int
    things: tuple[int, ...]
    stuff: tuple[int, ...]
    min_points: int
    raw_to_class: tuple[tuple[int, int], ...]
    class_to_raw: tuple[tuple[int, int], ...] | None = None
    raw_names: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        self._check("ClassVocabulary")

    # ----- manifest block ---------------------------------------------------------------------

    @classmethod
    def from_manifest_block(cls, block: Mapping[str, Any], where: str = "manifest classes") -> "ClassVocabulary":
        """Decode a manifest ``classes`` block (``Manifest.classes``, JSON types).

        Args:
            block: nuScenes keys label_source, names, ignore_index, things, stuff, min_points,
                general_names, general_to_challenge (list, index = general class); SemanticKITTI the
                same common keys and learning_map / inverse_map (objects with string keys).
            where: names the block in errors (e.g. the manifest's path).

        Raises:
            VocabularyError: not an object, a missing or unknown key, a wrong type, an id out of range
                (the message names the key and says to re-run ``lcps-prep``).
        """
        if not isinstance(block, Mapping):
            raise VocabularyError(f"{where}: the classes block is {type(block).__name__}, expected an object; "
                                  f"re-run `lcps-prep` to rewrite the manifest.")
        source = block.get("label_source")
        if source not in LABEL_SOURCES:
            raise VocabularyError(f"{where}: unknown label_source {source!r}; expected one of {list(LABEL_SOURCES)}.")
        expected = _COMMON_KEYS + _SOURCE_KEYS[source]
        missing = [k for k in expected if k not in block]
        if missing:
            raise VocabularyError(f"{where}: classes block lacks {missing}; re-run `lcps-prep` to rewrite the manifest.")
        extra = sorted(set(block) - set(expected))
        if extra:
            raise VocabularyError(f"{where}: unknown keys {extra} in the {source} classes block (expected "
                                  f"{sorted(expected)}); re-run `lcps-prep` to rewrite the manifest.")
        names = _str_list(block, "names", where)
        common = dict(label_source=source, names=names, ignore_index=_int(block["ignore_index"], "ignore_index", where),
                      things=_int_tuple(block, "things", where), stuff=_int_tuple(block, "stuff", where),
                      min_points=_int(block["min_points"], "min_points", where))
        if source == "nuscenes":
            general = _str_list(block, "general_names", where)
            g2c = _int_tuple(block, "general_to_challenge", where)
            if len(g2c) != len(general):
                raise VocabularyError(f"{where}: 'general_to_challenge' needs one entry per general class "
                                      f"({len(general)}), got {len(g2c)}.")
            return _build(cls, where, **common, raw_to_class=tuple(enumerate(g2c)), raw_names=general)
        learning = _int_map(block, "learning_map", where)
        inverse = _int_map(block, "inverse_map", where)
        return _build(cls, where, **common, raw_to_class=learning, class_to_raw=inverse)

    def to_manifest_block(self) -> dict[str, Any]:
        """The manifest ``classes`` block (JSON-ready; the same keys and values prep has always written)."""
        block: dict[str, Any] = {
            "label_source": self.label_source,
            "names": list(self.names),
            "ignore_index": self.ignore_index,
            "things": list(self.things),
            "stuff": list(self.stuff),
            "min_points": self.min_points,
        }
        if self.label_source == "nuscenes":
            block["general_names"] = list(self.raw_names or ())
            block["general_to_challenge"] = [c for _, c in self.raw_to_class]
        else:
            block["learning_map"] = {str(r): c for r, c in self.raw_to_class}
            block["inverse_map"] = {str(c): r for c, r in self.class_to_raw or ()}
        return block

    # ----- lookups ----------------------------------------------------------------------------

    @property
    def num_classes(self) -> int:
        """Number of class ids, the ignore class included."""
        return len(self.names)

    @cached_property
    def _raw_lut(self) -> np.ndarray:
        lut = np.full(max(r for r, _ in self.raw_to_class) + 1, -1, dtype=np.int64)
        for raw, c in self.raw_to_class:
            lut[raw] = c
        return lut

    @cached_property
    def _thing_lut(self) -> np.ndarray:
        lut = np.zeros(self.num_classes, dtype=bool)
        lut[list(self.things)] = True
        return lut

    def map_raw(self, raw: np.ndarray) -> MappedLabels:
        """Class of every raw label, under the unknown-label rule (module docstring).

        Args:
            raw: (N,) integer raw semantic ids (already decoded: nuScenes general class, KITTI
                ``raw_label & 0xFFFF``).

        Returns:
            MappedLabels: (N,) int64 classes, unknown raw labels -> ``ignore_index``, and their count.
        """
        r = np.asarray(raw)
        if r.size and not np.issubdtype(r.dtype, np.integer):
            raise TypeError(f"raw labels must be integers, got {r.dtype}.")
        r = r.astype(np.int64, copy=False)
        lut = self._raw_lut
        if r.size == 0 or (r.min() >= 0 and r.max() < lut.size):
            cls = lut[r]
        else:
            inside = (r >= 0) & (r < lut.size)
            cls = np.full(r.shape, -1, dtype=np.int64)
            cls[inside] = lut[r[inside]]
        unknown = cls < 0
        count = int(unknown.sum())
        ids: tuple[int, ...] = ()
        if count:
            ids = tuple(np.unique(r[unknown]).tolist())
            cls = np.where(unknown, self.ignore_index, cls)
        return MappedLabels(cls, count, ids, self.label_source, self.ignore_index)

    def inverse_table(self) -> np.ndarray:
        """(M,) uint32 raw id of every class id (SemanticKITTI submissions).

        Raises:
            ValueError: the vocabulary has no class -> raw map (nuScenes: submissions hold class ids).
        """
        if self.class_to_raw is None:
            raise ValueError(f"the {self.label_source} classes have no 'inverse_map' (class -> raw id); SemanticKITTI "
                             f"export needs shards written by `lcps-prep semantickitti`.")
        return np.asarray([r for _, r in self.class_to_raw], dtype=np.uint32)

    def inverse(self, classes: np.ndarray) -> np.ndarray:
        """Raw id of every class id.

        Args:
            classes: (N,) integer class ids 0..M-1 (model output after post-processing).

        Returns:
            (N,) uint32 raw ids.

        Raises:
            ValueError: no inverse map, or a class id outside 0..M-1 (a class is never unknown: it is
                the model's own output, so an out-of-range one is a bug, not data).
        """
        table = self.inverse_table()
        c = np.asarray(classes).astype(np.int64)
        if c.size and (c.min() < 0 or c.max() >= table.shape[0]):
            raise ValueError(f"class ids span {c.min()}..{c.max()}, outside 0..{table.shape[0] - 1}.")
        return table[c]

    def is_thing(self, classes: np.ndarray) -> np.ndarray:
        """(N,) bool: whether each class id 0..M-1 is a thing class."""
        return self._thing_lut[np.asarray(classes).astype(np.int64)]

    # ----- validation -------------------------------------------------------------------------

    def _check(self, where: str) -> None:
        m = len(self.names)
        if m < 2 or len(set(self.names)) != m:
            raise VocabularyError(f"{where}: 'names' must be at least 2 distinct class names, got {list(self.names)}.")
        if self.label_source not in LABEL_SOURCES:
            raise VocabularyError(f"{where}: unknown label_source {self.label_source!r}; expected one of "
                                  f"{list(LABEL_SOURCES)}.")
        if not 0 <= self.ignore_index < m:
            raise VocabularyError(f"{where}: 'ignore_index' {self.ignore_index} outside the class ids 0..{m - 1}.")
        for key in ("things", "stuff"):
            ids = getattr(self, key)
            if list(ids) != sorted(set(ids)) or any(not 0 <= c < m for c in ids):
                raise VocabularyError(f"{where}: '{key}' must be distinct ascending class ids in 0..{m - 1}, "
                                      f"got {list(ids)}.")
        every = sorted([*self.things, *self.stuff, self.ignore_index])
        if every != list(range(m)):
            raise VocabularyError(f"{where}: 'things', 'stuff' and 'ignore_index' must name every class id "
                                  f"0..{m - 1} exactly once, got things {list(self.things)}, stuff "
                                  f"{list(self.stuff)}, ignore {self.ignore_index}.")
        if self.min_points < 0:
            raise VocabularyError(f"{where}: 'min_points' must be >= 0, got {self.min_points}.")
        key = "general_to_challenge" if self.label_source == "nuscenes" else "learning_map"
        if not self.raw_to_class:
            raise VocabularyError(f"{where}: '{key}' is empty.")
        raws = [r for r, _ in self.raw_to_class]
        if raws != sorted(set(raws)) or raws[0] < 0:
            raise VocabularyError(f"{where}: '{key}' raw ids must be distinct and >= 0.")
        bad = sorted({c for _, c in self.raw_to_class if not 0 <= c < m})
        if bad:
            raise VocabularyError(f"{where}: '{key}' maps to class ids {bad} outside 0..{m - 1}.")
        if self.raw_names is not None and len(self.raw_names) != len(raws):
            raise VocabularyError(f"{where}: 'general_names' has {len(self.raw_names)} names for {len(raws)} raw ids.")
        if self.class_to_raw is not None:
            if [c for c, _ in self.class_to_raw] != list(range(m)):
                missing = sorted(set(range(m)) - {c for c, _ in self.class_to_raw})
                raise VocabularyError(f"{where}: 'inverse_map' must list every class id 0..{m - 1} once"
                                      + (f"; it lacks {missing}" if missing else "") + ".")
            forward = dict(self.raw_to_class)
            wrong = [(c, r) for c, r in self.class_to_raw if forward.get(r) != c]
            if wrong:
                raise VocabularyError(f"{where}: 'inverse_map' entries {wrong} (class -> raw) are not mapped back to "
                                      f"their class by '{key}'.")


def _build(cls: type[ClassVocabulary], where: str, **fields: Any) -> ClassVocabulary:
    """Construct, naming ``where`` (not the class) in validation errors."""
    try:
        return cls(**fields)
    except VocabularyError as exc:
        raise VocabularyError(str(exc).replace("ClassVocabulary", where, 1)) from None


def _int(value: Any, key: str, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise VocabularyError(f"{where}: '{key}' must be an integer, got {value!r}.")
    return int(value)


def _int_tuple(block: Mapping[str, Any], key: str, where: str) -> tuple[int, ...]:
    value = block[key]
    if not isinstance(value, (list, tuple)):
        raise VocabularyError(f"{where}: '{key}' must be a list of integers, got {type(value).__name__}.")
    return tuple(_int(v, key, where) for v in value)


def _str_list(block: Mapping[str, Any], key: str, where: str) -> tuple[str, ...]:
    value = block[key]
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise VocabularyError(f"{where}: '{key}' must be a list of strings, got {value!r:.80}.")
    return tuple(value)


def _int_map(block: Mapping[str, Any], key: str, where: str) -> tuple[tuple[int, int], ...]:
    """A JSON object with integer-string keys -> (key, value) pairs sorted by key."""
    value = block[key]
    if not isinstance(value, Mapping):
        raise VocabularyError(f"{where}: '{key}' must be an object (id -> id), got {type(value).__name__}.")
    pairs = []
    for k, v in value.items():
        try:
            ki = int(k)
        except (TypeError, ValueError):
            raise VocabularyError(f"{where}: '{key}' key {k!r} is not an integer id.") from None
        pairs.append((ki, _int(v, key, where)))
    return tuple(sorted(pairs))


__all__ = ["ClassVocabulary", "LABEL_SOURCES", "MappedLabels", "UnknownLabelWarning", "VocabularyError"]
