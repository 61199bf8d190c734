"""Helpers for the official-network fixture (``../shared/official_lcps``): the closed-form weight
recipe, the fixture's grid, and the cases. Tests that use it skip when the fixture is absent."""

from __future__ import annotations

import csv
import dataclasses
import functools
import os
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch

from lcps_model.nn.config import GridConfig, ModelConfig, model_preset

REPO = Path(__file__).resolve().parents[2]
FIXTURE = Path(os.environ.get("LCPS_OFFICIAL_FIXTURE", REPO.parent / "shared" / "official_lcps"))
CASES = {"nuscenes": ("case_nuscenes.npz", "state_dict_keys_nuscenes.tsv", "nuscenes-full"),
         "kitti": ("case_kitti.npz", "state_dict_keys_kitti.tsv", "semantickitti-full")}


def fixture_dir() -> Path:
    """The fixture folder; skips the calling test when it is absent."""
    if not (FIXTURE / "README.md").is_file():
        pytest.skip(f"official LCPS fixture not found at {FIXTURE} (set LCPS_OFFICIAL_FIXTURE)")
    return FIXTURE


def key_rows(case: str) -> list[dict[str, str]]:
    """The official state-dict listing of a case: key, shape, numel, fan_in, gain, recipe_sum_f64, ..."""
    with open(fixture_dir() / CASES[case][1], newline="") as f:
        return list(csv.DictReader(f, delimiter="\t"))


def _shape(text: str) -> tuple[int, ...]:
    return tuple(int(s) for s in text.strip("()").split(",") if s.strip())


def recipe_tensor(key: str, shape: tuple[int, ...]) -> np.ndarray:
    """The fixture README's closed-form weight of one key (float32; int64 0 for num_batches_tracked)."""
    if key.endswith("num_batches_tracked"):
        return np.zeros((), dtype=np.int64)
    u = np.random.default_rng(zlib.crc32(key.encode("utf-8"))).random(shape)
    if key.endswith("running_mean"):
        value = 0.1 * (2 * u - 1)
    elif key.endswith("running_var"):
        value = 0.5 + u
    elif len(shape) >= 2:
        gain = 1.5 if len(shape) == 5 else 1.0
        value = gain * (2 * u - 1) * np.sqrt(3.0 / int(np.prod(shape[1:])))
    elif key.endswith("weight"):
        value = 1 + 0.2 * (u - 0.5)
    else:
        value = 0.1 * (2 * u - 1)
    return value.astype(np.float32)


def recipe_state_dict(case: str) -> dict[str, torch.Tensor]:
    """Official-keyed weights of a case, from the recipe, in the listing's order (a new dict; the
    tensors are shared between calls and must not be modified in place)."""
    return dict(_recipe(case))


@functools.lru_cache(maxsize=2)
def _recipe(case: str) -> dict[str, torch.Tensor]:
    return {r["key"]: torch.from_numpy(np.asarray(recipe_tensor(r["key"], _shape(r["shape"]))))
            for r in key_rows(case)}


def load_case(case: str) -> dict[str, np.ndarray]:
    with np.load(fixture_dir() / CASES[case][0]) as npz:
        return {k: npz[k] for k in npz.files}


def fixture_grid(arrays: dict[str, np.ndarray]) -> GridConfig:
    """The fixture's grid (48 x 36 x 32 over the official metric ranges)."""
    lo, hi = arrays["min_volume_space"], arrays["max_volume_space"]
    return GridConfig(shape=tuple(int(s) for s in arrays["grid_size"]), rho_range=(float(lo[0]), float(hi[0])),
                      phi_range=(float(lo[1]), float(hi[1])), z_range=(float(lo[2]), float(hi[2])))


def fixture_model_config(case: str, arrays: dict[str, np.ndarray]) -> ModelConfig:
    """The full model of the case's dataset preset on the fixture's grid."""
    return dataclasses.replace(model_preset(CASES[case][2]), grid=fixture_grid(arrays))


def close(ours: torch.Tensor | np.ndarray, ref: np.ndarray, what: str, rel: float = 1e-4) -> None:
    """The fixture's acceptance rule: |ours - ref| <= rel * max|ref| everywhere."""
    ours = ours.detach().cpu().numpy() if isinstance(ours, torch.Tensor) else np.asarray(ours)
    assert ours.shape == ref.shape, f"{what}: shape {ours.shape} != official {ref.shape}"
    err = float(np.abs(ours.astype(np.float64) - ref.astype(np.float64)).max()) if ref.size else 0.0
    scale = float(np.abs(ref).max()) if ref.size else 0.0
    assert err <= rel * scale, f"{what}: max |diff| {err:.3g} > {rel} * max|official| {scale:.3g}"
