"""Versioned definition of the LCPS shard format: the only contract between prep and model."""

from schemas.tables import (
    SCHEMA_VERSION,
    TABLES,
    alignment_schema,
    cameras_schema,
    frames_schema,
    points_schema,
    check_schema_version,
    SchemaVersionError,
)
from schemas.manifest import Manifest, read_manifest, write_manifest, MANIFEST_NAME
from schemas.vocabulary import ClassVocabulary, UnknownLabelWarning, VocabularyError

__all__ = [
    "SCHEMA_VERSION",
    "TABLES",
    "alignment_schema",
    "cameras_schema",
    "frames_schema",
    "points_schema",
    "check_schema_version",
    "SchemaVersionError",
    "Manifest",
    "read_manifest",
    "write_manifest",
    "MANIFEST_NAME",
    "ClassVocabulary",
    "UnknownLabelWarning",
    "VocabularyError",
]
