"""Map the label columns stored in a shard to training labels (semantic class + instance id).

The class vocabulary and mapping travel in the shard manifest (``Manifest.classes``), so this module
knows nothing about a dataset beyond the manifest's ``label_source``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np


class LabelError(ValueError):
    """A manifest class block or a stored label column cannot be mapped to training labels."""


@dataclass(frozen=True)
class LabelMapper:
    """Turns a frame's stored label columns into (semantic, instance) arrays.

    Attributes:
        label_source: "nuscenes" or "semantickitti" (from the manifest).
        num_classes: number of challenge / train classes including ignore (len(names)).
        ignore_index: the ignore class (0 for both datasets).
        things: thing class ids.
        lut: (L,) int64 lookup from the stored class value (nuScenes general class, KITTI raw
            semantic id) to the challenge / train class.
    """

    label_source: str
    num_classes: int
    ignore_index: int
    things: tuple[int, ...]
    lut: np.ndarray

    @classmethod
    def from_classes(cls, classes: dict[str, Any], where: str = "manifest") -> "LabelMapper":
        """Build the mapper from a manifest ``classes`` block (see schemas.classes)."""
        source = classes.get("label_source")
        missing = [k for k in ("names", "ignore_index", "things") if k not in classes]
        if missing:
            raise LabelError(f"{where}: classes block lacks {missing}; re-run `lcps-prep` to rewrite the manifest.")
        if source == "nuscenes":
            g2c = classes.get("general_to_challenge")
            if g2c is None or len(g2c) != 32:
                raise LabelError(
                    f"{where}: nuScenes classes need 'general_to_challenge' with 32 entries, got {g2c!r}."
                )
            lut = np.asarray(g2c, dtype=np.int64)
        elif source == "semantickitti":
            lm = classes.get("learning_map")
            if not lm:
                raise LabelError(f"{where}: SemanticKITTI classes need a 'learning_map', none found.")
            # Raw semantic ids live in the lower 16 bits; unlisted ids map to ignore.
            lut = np.full(1 << 16, int(classes["ignore_index"]), dtype=np.int64)
            for raw, train_id in lm.items():
                lut[int(raw)] = int(train_id)
        else:
            raise LabelError(
                f"{where}: unknown label_source {source!r}; expected 'nuscenes' or 'semantickitti'."
            )
        num_classes = len(classes["names"])
        if lut.max() >= num_classes or lut.min() < 0:
            raise LabelError(f"{where}: label map values must lie in 0..{num_classes - 1}, got {lut.min()}..{lut.max()}.")
        return cls(source, num_classes, int(classes["ignore_index"]), tuple(int(t) for t in classes["things"]), lut)

    @functools.cached_property
    def _panoptic_luts(self) -> tuple[np.ndarray, np.ndarray]:
        """(sem, inst) (65536,) int64 lookups over every uint16 panoptic value ``general*1000+instance``:
        one gather each per frame instead of a division, a class gather and a thing test (4x faster)."""
        value = np.arange(1 << 16, dtype=np.int64)
        sem = self.lut[np.minimum(value // 1000, self.lut.size - 1)]  # larger classes are refused before lookup
        return sem, np.where(self._thing_mask(sem), value, 0)

    def _thing_mask(self, sem: np.ndarray) -> np.ndarray:
        is_thing = np.zeros(self.num_classes, dtype=bool)
        is_thing[list(self.things)] = True
        return is_thing[sem]

    def map_nuscenes(self, panoptic: np.ndarray | None, lidarseg: np.ndarray | None, where: str) -> tuple[np.ndarray, np.ndarray] | None:
        """nuScenes labels.

        Args:
            panoptic: (N,) uint16 ``general*1000+instance`` or None.
            lidarseg: (N,) uint8 general class or None (used only without panoptic; no instances then).
            where: names the frame in errors.

        Returns:
            (sem, inst) (N,) int64 each: challenge class, instance id (= the panoptic value, unique in
            the frame; 0 for stuff and ignore points), or None when the frame has no labels.
        """
        if panoptic is not None:
            if panoptic.size and int(panoptic.max()) // 1000 >= self.lut.size:
                raise LabelError(f"{where}: panoptic general class {int(panoptic.max()) // 1000} outside 0..31.")
            if panoptic.dtype == np.uint16:  # as stored (schemas.tables.points_schema)
                sem_of, inst_of = self._panoptic_luts
                return sem_of[panoptic], inst_of[panoptic]
            general = panoptic.astype(np.int64) // 1000
            sem = self.lut[general]
            inst = np.where(self._thing_mask(sem), panoptic.astype(np.int64), 0)
            return sem, inst
        if lidarseg is not None:
            general = lidarseg.astype(np.int64)
            if general.size and general.max() >= self.lut.size:
                raise LabelError(f"{where}: lidarseg general class {general.max()} outside 0..31.")
            sem = self.lut[general]
            return sem, np.zeros_like(sem)
        return None

    def map_semantickitti(self, raw_label: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
        """SemanticKITTI labels.

        Args:
            raw_label: (N,) uint32 ``semantic | instance << 16`` or None.

        Returns:
            (sem, inst) (N,) int64: train id, and for thing points ``instance * num_classes + sem``
            (never 0, unique per (class, instance) in the frame); 0 elsewhere. None without labels.
        """
        if raw_label is None:
            return None
        raw = raw_label.astype(np.int64)
        sem = self.lut[raw & 0xFFFF]
        inst = np.where(self._thing_mask(sem), (raw >> 16) * self.num_classes + sem, 0)
        return sem, inst
