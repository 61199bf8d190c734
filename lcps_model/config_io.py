"""Frozen config dataclasses from and to JSON: typed construction and dotted ``key=value`` overrides.

One implementation for every config of the model package (``ModelConfig``, ``TrainConfig`` and the
nested ones), so a saved ``config.json`` and a ``--set`` override are checked by the same rules.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from typing import Any, TypeVar

T = TypeVar("T")


def build_dataclass(cls: type[T], data: dict[str, Any], where: str) -> T:
    """``cls(**data)`` with every value checked and converted to its annotated type, nested
    dataclasses included (JSON lists become tuples, ints become floats where a float is expected).

    Args:
        cls: a dataclass type.
        data: a mapping such as ``dataclasses.asdict(cls(...))`` or its JSON round trip.
        where: the name used in messages (e.g. "TrainConfig").

    Raises:
        ValueError: an unknown key (listing the valid ones), a value of the wrong type, or a value
            the dataclass's own checks refuse; the message names the dotted field.
    """
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a mapping, got {data!r}.")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; valid: {sorted(names)}.")
    kwargs = {k: _coerce(hints[k], v, f"{where}.{k}") for k, v in data.items()}
    try:
        return cls(**kwargs)
    except TypeError as err:
        raise ValueError(f"{where}: {err}") from None


def apply_overrides(cfg: T, overrides: list[str]) -> T:
    """Return ``cfg`` (a config dataclass) with ``key=value`` overrides; dotted keys reach nested configs.

    Values are parsed as JSON (``0.5``, ``true``, ``null``, ``[1, 2]``), else taken as strings.
    Example: ``["lr=0.001", "model.pvp_heads=4", "model.grid.shape=[120,90,16]"]``.

    Raises:
        ValueError: a malformed item, an unknown key (listing the valid ones at that level) or a bad value.
    """
    data = dataclasses.asdict(cfg)
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ValueError(f"override {item!r} is not of the form key=value (e.g. lr=0.001).")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        node = data
        parts = key.strip().split(".")
        for depth, part in enumerate(parts):
            if not isinstance(node, dict) or part not in node:
                valid = sorted(node) if isinstance(node, dict) else []
                raise ValueError(f"override {item!r}: unknown key {'.'.join(parts[:depth + 1])!r}; valid: {valid}")
            if depth == len(parts) - 1:
                if isinstance(node[part], dict):
                    raise ValueError(f"override {item!r}: {key!r} is a group; set one of {sorted(node[part])}.")
                node[part] = value
            else:
                node = node[part]
    return build_dataclass(type(cfg), data, type(cfg).__name__)


def _coerce(hint: Any, value: Any, where: str) -> Any:
    """Check / convert a JSON value to the annotated type (ints to floats, lists to tuples)."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _coerce(option, value, where)
            except ValueError as err:
                errors.append(str(err))
        raise ValueError(errors[0] if errors else f"{where}: got {value!r}.")
    if dataclasses.is_dataclass(hint):
        if isinstance(value, hint):
            return value
        return build_dataclass(hint, value, where)
    if origin is typing.Literal:
        if value not in typing.get_args(hint):
            raise ValueError(f"{where}: got {value!r}, expected one of {typing.get_args(hint)}.")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where}: expected a list, got {value!r}.")
        args = typing.get_args(hint)
        fixed = args and args[-1] is not Ellipsis
        if fixed and len(args) != len(value):
            raise ValueError(f"{where}: expected {len(args)} values, got {value!r}.")
        items = args if fixed else [args[0] if args else Any] * len(value)
        return tuple(v if item is Any else _coerce(item, v, where) for item, v in zip(items, value))
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where}: expected true or false, got {value!r}.")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where}: expected an integer, got {value!r}.")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where}: expected a number, got {value!r}.")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"{where}: expected a string, got {value!r}.")
        return value
    return value
