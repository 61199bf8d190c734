"""nuScenes JSON tables: record builders and the writer (field sets as in v1.0-mini)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from schemas.classes import NUSCENES_GENERAL

CORE_TABLES = ("category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor",
               "ego_pose", "log", "scene", "sample", "sample_data", "sample_annotation", "map")
LABEL_TABLES = ("lidarseg", "panoptic")

ATTRIBUTES = (
    ("cb5118da1ab342aa947717dc53544259", "vehicle.moving", "Vehicle is moving."),
    ("c3246a1e22a14fcb878aa61e69ae3329", "vehicle.stopped", "Vehicle, with a driver/rider in/on it, is currently stationary but has an intent to move."),
    ("58aa28b1c2a54dc88e169808c07331e3", "vehicle.parked", "Vehicle is stationary (usually for longer duration) with no immediate intent to move."),
    ("a14936d865eb4216b396adae8cb3939c", "cycle.with_rider", "There is a rider on the bicycle or motorcycle."),
    ("5a655f9751944309a277276b8f473452", "cycle.without_rider", "There is NO rider on the bicycle or motorcycle."),
    ("03aa62109bf043afafdea7d875dd4f43", "pedestrian.sitting_lying_down", "The human is sitting or lying down."),
    ("4d8821270b4a47e3a8a300cbec48188e", "pedestrian.standing", "The human is standing."),
    ("ab83627ff28b465b85c427162dec722f", "pedestrian.moving", "The human is moving."),
)
"""The real nuScenes attribute records (token, name, description)."""

VISIBILITY = (("1", "v0-40"), ("2", "v40-60"), ("3", "v60-80"), ("4", "v80-100"))


def new_token(rng: np.random.Generator) -> str:
    """A 32-hex-digit token drawn from rng."""
    return rng.bytes(16).hex()


@dataclass
class Tables:
    """The records of every table, filled by the generator, written once at the end."""

    rows: dict = field(default_factory=lambda: {name: [] for name in CORE_TABLES + LABEL_TABLES})

    def add(self, table: str, **record) -> dict:
        """Append one record (fields as keyword arguments) and return it."""
        self.rows[table].append(record)
        return record

    def add_static(self, rng: np.random.Generator) -> dict[int, str]:
        """category (32 lidarseg classes with index), attribute and visibility records.

        Returns:
            general class index -> category token.
        """
        tokens = {}
        for i, name in enumerate(NUSCENES_GENERAL):
            tokens[i] = new_token(rng)
            self.add("category", token=tokens[i], name=name, description=f"Generated class {name}.", index=i)
        for token, name, desc in ATTRIBUTES:
            self.add("attribute", token=token, name=name, description=desc)
        for token, level in VISIBILITY:
            lo, hi = level[1:].split("-")
            self.add("visibility", description=f"visibility of whole object is between {lo} and {hi}%",
                     token=token, level=level)
        return tokens

    def link_chain(self, table: str, records: list[dict]) -> None:
        """Set prev/next of records (already in order) to form one chain ('' at the ends)."""
        for i, rec in enumerate(records):
            rec["prev"] = records[i - 1]["token"] if i > 0 else ""
            rec["next"] = records[i + 1]["token"] if i + 1 < len(records) else ""

    def write(self, table_dir: Path) -> None:
        """Write every table as ``<table_dir>/<name>.json`` (deterministic bytes)."""
        table_dir.mkdir(parents=True, exist_ok=True)
        for name, records in self.rows.items():
            with open(table_dir / f"{name}.json", "w", encoding="utf-8") as f:
                json.dump(records, f, indent=0)
                f.write("\n")


def attribute_token(general: int, moving: bool) -> list[str]:
    """Attribute tokens of an annotation of a general class, moving or not."""
    by_name = {name: token for token, name, _ in ATTRIBUTES}
    if general in (2, 3, 4, 6):
        return [by_name["pedestrian.moving" if moving else "pedestrian.standing"]]
    if general in (14, 21):
        return [by_name["cycle.with_rider" if moving else "cycle.without_rider"]]
    if general in (15, 16, 17, 18, 19, 20, 22, 23):
        return [by_name["vehicle.moving" if moving else "vehicle.parked"]]
    return []
