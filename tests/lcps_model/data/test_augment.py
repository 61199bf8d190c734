"""Alignment-preserving augmentation: hand-computed flips / rotations, determinism."""

from __future__ import annotations

import math

import pytest
import torch

from lcps_model.data.augment import AugmentConfig, augment_frame, transform_frame
from lcps_model.data.sample import FrameSample


def _sample() -> FrameSample:
    images = torch.arange(2 * 3 * 2 * 4, dtype=torch.uint8).reshape(2, 3, 2, 4)
    return FrameSample(
        token="t", xyz=torch.tensor([[1.0, 2.0, 3.0], [-4.0, 0.5, -1.0]]), intensity=torch.tensor([1.0, 2.0]),
        sem=torch.tensor([1, 2]), inst=torch.tensor([5, 0]),
        pair_point=torch.tensor([0, 1, 1]), pair_camera=torch.tensor([0, 0, 1]),
        pair_uv=torch.tensor([[0.0, 3.0], [10.5, 4.0], [99.0, 7.0]]),
        camera_size=torch.tensor([[1600, 900], [100, 50]]), camera_valid=torch.tensor([True, True]), images=images,
    )


def test_flip_x_mirrors_points_images_and_u():
    s = _sample()
    out = transform_frame(s, flip_x=True, flip_y=False, angle=0.0, shift=torch.zeros(3))
    assert out.xyz.tolist() == [[-1.0, 2.0, 3.0], [4.0, 0.5, -1.0]]
    # u -> W - 1 - u of each pair's own camera; v untouched
    assert out.pair_uv.tolist() == [[1599.0, 3.0], [1588.5, 4.0], [0.0, 7.0]]
    assert torch.equal(out.images, s.images.flip(-1))
    assert out.images[0, 0, 0].tolist() == [3, 2, 1, 0]
    # the input is not modified
    assert s.pair_uv[0, 0] == 0.0 and s.xyz[0, 0] == 1.0


def test_flip_y_mirrors_and_two_flips_cancel_on_images():
    s = _sample()
    y = transform_frame(s, False, True, 0.0, torch.zeros(3))
    assert y.xyz.tolist() == [[1.0, -2.0, 3.0], [-4.0, -0.5, -1.0]]
    assert y.pair_uv[0, 0] == 1599.0
    both = transform_frame(s, True, True, 0.0, torch.zeros(3))
    assert torch.equal(both.pair_uv, s.pair_uv) and torch.equal(both.images, s.images)
    assert both.xyz.tolist() == [[-1.0, -2.0, 3.0], [4.0, -0.5, -1.0]]


def test_rotation_and_translation_hand_computed():
    s = _sample()
    out = transform_frame(s, False, False, math.pi / 2, torch.tensor([1.0, -1.0, 0.5]))
    torch.testing.assert_close(out.xyz, torch.tensor([[-2.0 + 1, 1.0 - 1, 3.5], [-0.5 + 1, -4.0 - 1, -0.5]]))
    assert torch.equal(out.pair_uv, s.pair_uv) and torch.equal(out.images, s.images)
    assert out.xyz.dtype == torch.float32


def test_same_seed_same_result_different_seed_differs():
    cfg = AugmentConfig()
    s = _sample()
    a = augment_frame(s, cfg, torch.Generator().manual_seed(3))
    b = augment_frame(s, cfg, torch.Generator().manual_seed(3))
    assert torch.equal(a.xyz, b.xyz) and torch.equal(a.pair_uv, b.pair_uv)
    outs = {tuple(augment_frame(s, cfg, torch.Generator().manual_seed(k)).xyz.flatten().tolist()) for k in range(5)}
    assert len(outs) == 5


def test_disabled_augmentation_is_identity():
    cfg = AugmentConfig(flip_x_prob=0.0, flip_y_prob=0.0, rotate_max=0.0, translate_xy=0.0)
    s = _sample()
    out = augment_frame(s, cfg, torch.Generator().manual_seed(0))
    assert torch.equal(out.xyz, s.xyz) and torch.equal(out.pair_uv, s.pair_uv)


def test_translation_stays_in_range():
    cfg = AugmentConfig(flip_x_prob=0.0, flip_y_prob=0.0, rotate_max=0.0, translate_xy=2.0)
    s = _sample()
    for k in range(20):
        d = augment_frame(s, cfg, torch.Generator().manual_seed(k)).xyz - s.xyz
        assert float(d[:, :2].abs().max()) <= 2.0 and float(d[:, 2].abs().max()) == 0.0


def test_bad_config_rejected():
    with pytest.raises(ValueError, match="flip_x_prob"):
        AugmentConfig(flip_x_prob=1.5)
