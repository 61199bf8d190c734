"""Class vocabularies of the supported datasets (facts from the datasets' documentation).

The prep stage writes these into every shard manifest (``Manifest.classes``, through
``ClassVocabulary.to_manifest_block``); the model stage reads them from the manifest
(``ClassVocabulary.from_manifest_block``), never from here, so a shard folder is self-describing.
"""

from __future__ import annotations

from schemas.vocabulary import ClassVocabulary

NUSCENES_GENERAL = (
    "noise", "animal", "human.pedestrian.adult", "human.pedestrian.child",
    "human.pedestrian.construction_worker", "human.pedestrian.personal_mobility",
    "human.pedestrian.police_officer", "human.pedestrian.stroller", "human.pedestrian.wheelchair",
    "movable_object.barrier", "movable_object.debris", "movable_object.pushable_pullable",
    "movable_object.trafficcone", "static_object.bicycle_rack", "vehicle.bicycle",
    "vehicle.bus.bendy", "vehicle.bus.rigid", "vehicle.car", "vehicle.construction",
    "vehicle.emergency.ambulance", "vehicle.emergency.police", "vehicle.motorcycle",
    "vehicle.trailer", "vehicle.truck", "flat.driveable_surface", "flat.other", "flat.sidewalk",
    "flat.terrain", "static.manmade", "static.other", "static.vegetation", "vehicle.ego",
)
"""nuScenes lidarseg general classes; the index is the uint8 value in lidarseg files."""

NUSCENES_CHALLENGE = (
    "ignore", "barrier", "bicycle", "bus", "car", "construction_vehicle", "motorcycle",
    "pedestrian", "traffic_cone", "trailer", "truck", "driveable_surface", "other_flat",
    "sidewalk", "terrain", "manmade", "vegetation",
)
"""nuScenes lidarseg/panoptic challenge classes; 0 is ignore for the benchmark (noise and the unmapped
general classes: void in every answer, but trained as a class, docs/design.md, Losses), things 1..10,
stuff 11..16."""

_CHALLENGE_FROM_GENERAL = {
    9: 1, 14: 2, 15: 3, 16: 3, 17: 4, 18: 5, 21: 6, 2: 7, 3: 7, 4: 7, 6: 7,
    12: 8, 22: 9, 23: 10, 24: 11, 25: 12, 26: 13, 27: 14, 28: 15, 30: 16,
}
NUSCENES_GENERAL_TO_CHALLENGE = tuple(_CHALLENGE_FROM_GENERAL.get(i, 0) for i in range(32))
"""(32,) challenge class of each general class; 0 = ignore."""

SEMANTICKITTI_CLASSES = (
    "ignore", "car", "bicycle", "motorcycle", "truck", "other-vehicle", "person", "bicyclist",
    "motorcyclist", "road", "parking", "sidewalk", "other-ground", "building", "fence",
    "vegetation", "trunk", "terrain", "pole", "traffic-sign",
)
"""SemanticKITTI train ids; 0 is ignore for the benchmark (unlabelled / outlier: void in every answer,
but trained as a class, docs/design.md, Losses), things 1..8, stuff 9..19."""

SEMANTICKITTI_LEARNING_MAP = {
    0: 0, 1: 0, 52: 0, 99: 0, 10: 1, 252: 1, 11: 2, 15: 3, 18: 4, 258: 4,
    13: 5, 16: 5, 20: 5, 256: 5, 257: 5, 259: 5, 30: 6, 254: 6, 31: 7, 253: 7,
    32: 8, 255: 8, 40: 9, 60: 9, 44: 10, 48: 11, 49: 12, 50: 13, 51: 14, 70: 15,
    71: 16, 72: 17, 80: 18, 81: 19,
}
"""Raw SemanticKITTI semantic id (lower 16 bits of a .label) -> train id; unlisted ids are unknown
labels (schemas.vocabulary: mapped to the ignore class 0 and counted)."""

SEMANTICKITTI_INVERSE_MAP = {
    0: 0, 1: 10, 2: 11, 3: 15, 4: 18, 5: 20, 6: 30, 7: 31, 8: 32, 9: 40, 10: 44,
    11: 48, 12: 49, 13: 50, 14: 51, 15: 70, 16: 71, 17: 72, 18: 80, 19: 81,
}
"""Train id -> raw semantic id written into submission .label files."""


def nuscenes_vocabulary() -> ClassVocabulary:
    """The nuScenes challenge vocabulary: general class (raw label) -> challenge class."""
    return ClassVocabulary(
        label_source="nuscenes", names=NUSCENES_CHALLENGE, ignore_index=0, things=tuple(range(1, 11)),
        stuff=tuple(range(11, 17)), min_points=15, raw_to_class=tuple(enumerate(NUSCENES_GENERAL_TO_CHALLENGE)),
        raw_names=NUSCENES_GENERAL,
    )


def semantickitti_vocabulary() -> ClassVocabulary:
    """The SemanticKITTI vocabulary: raw semantic id -> train id (learning map) and back (inverse map)."""
    return ClassVocabulary(
        label_source="semantickitti", names=SEMANTICKITTI_CLASSES, ignore_index=0, things=tuple(range(1, 9)),
        stuff=tuple(range(9, 20)), min_points=50, raw_to_class=tuple(sorted(SEMANTICKITTI_LEARNING_MAP.items())),
        class_to_raw=tuple(sorted(SEMANTICKITTI_INVERSE_MAP.items())),
    )


def nuscenes_class_info() -> dict:
    """The ``classes`` block of a nuScenes manifest (JSON-ready): ``nuscenes_vocabulary().to_manifest_block()``."""
    return nuscenes_vocabulary().to_manifest_block()


def semantickitti_class_info() -> dict:
    """The ``classes`` block of a SemanticKITTI manifest (JSON-ready; map keys as strings)."""
    return semantickitti_vocabulary().to_manifest_block()
