"""The official nuScenes scene splits, shipped as package data (``splits.json``)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from importlib import resources

from lcps_prep.errors import PrepError


def load_splits() -> dict[str, tuple[str, ...]]:
    """Split name -> scene names, as published with the nuScenes devkit 1.2.0.

    Returns:
        dict with keys train, val, test, mini_train, mini_val (700, 150, 150, 8, 2 scenes).
    """
    text = resources.files("lcps_prep.nuscenes").joinpath("splits.json").read_text(encoding="utf-8")
    return {name: tuple(scenes) for name, scenes in json.loads(text)["splits"].items()}


def split_scenes(split: str) -> tuple[str, ...]:
    """The scene names of one official split.

    Raises:
        PrepError: unknown split name (lists the valid ones).
    """
    splits = load_splits()
    if split not in splits:
        raise PrepError(f"unknown nuScenes split {split!r}; choose one of {sorted(splits)}.")
    return splits[split]


def preview(names: Sequence[str], limit: int = 10) -> str:
    """A short printable list of names for error messages: the first ``limit`` and a count."""
    shown = ", ".join(names[:limit])
    more = f", ... ({len(names)} in all)" if len(names) > limit else ""
    return f"[{shown}{more}]"


def choose_scenes(present: Sequence[str], split: str | None, scenes: Sequence[str] | None, where: str,
                  allow_partial: bool = False) -> list[str]:
    """Scenes to process, in the order of ``present`` (the scene table).

    Args:
        present: scene names in the dataset, scene-table order.
        split: official split name, or None for all scenes.
        scenes: explicit names, or None; with a split they must belong to it.
        where: the scene table path, for messages.
        allow_partial: accept a split (without an explicit scene list) of which some scenes are not in
            the dataset; by default that is refused, saying how many are missing.

    Returns:
        selected names, scene-table order, no repeats.

    Raises:
        PrepError: unknown split, requested scene absent or outside the split, nothing selected, a
            partial split without ``allow_partial``.
    """
    chosen = set(present)
    if split is not None:
        in_split = split_scenes(split)
        chosen &= set(in_split)
        missing = [s for s in in_split if s not in set(present)]
        if chosen and missing and scenes is None and not allow_partial:
            raise PrepError(
                f"{where}: split {split!r} has {len(in_split)} scenes but {len(missing)} of them are not in this "
                f"dataset (e.g. {preview(missing, 3)}); only {len(chosen)} would be used. Use the version that holds "
                f"the split (mini_train/mini_val for v1.0-mini, train/val for v1.0-trainval), or pass "
                f"--allow-partial-split to use the {len(chosen)} present (recorded as partial).")
        if not chosen:
            raise PrepError(
                f"{where}: split {split!r} selects none of the {len(present)} scenes {preview(present)}; "
                f"pick a split of this dataset's version (mini_train/mini_val for v1.0-mini, train/val for "
                f"v1.0-trainval, test for v1.0-test)."
            )
    if scenes is not None:
        wanted = list(scenes)
        if not wanted:
            raise PrepError("an empty list of scenes selects nothing; pass scene names or leave scenes out.")
        absent = [s for s in wanted if s not in present]
        if absent:
            raise PrepError(f"{where}: scene(s) {absent} not in this dataset; it holds {preview(present)}. Check the names or the version.")
        outside = [s for s in wanted if s not in chosen]
        if outside:
            raise PrepError(f"scene(s) {outside} are not in split {split!r}; drop them or the split.")
        chosen &= set(wanted)
    return [name for name in present if name in chosen]
