"""ACPA pixel-feature sampling: hand-computed bilinear values, corners, flips, batching, gradients."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lcps_model.nn.image import sample_pixel_features


def _reference(fmap: np.ndarray, u: float, v: float, w: int, h: int) -> np.ndarray:
    """Bilinear value of one (C, hf, wf) map at original pixel (u, v) of a (w, h) image, by hand."""
    _, hf, wf = fmap.shape
    x, y = u * (wf - 1) / (w - 1), v * (hf - 1) / (h - 1)
    x0, y0 = min(int(np.floor(x)), wf - 2), min(int(np.floor(y)), hf - 2)
    fx, fy = x - x0, y - y0
    return ((1 - fx) * (1 - fy) * fmap[:, y0, x0] + fx * (1 - fy) * fmap[:, y0, x0 + 1]
            + (1 - fx) * fy * fmap[:, y0 + 1, x0] + fx * fy * fmap[:, y0 + 1, x0 + 1])


def test_hand_computed_two_by_two() -> None:
    fmap = torch.tensor([[[0.0, 1.0], [2.0, 3.0]]])[None]  # (1, 1, 2, 2)
    uv = torch.tensor([[0.25, 0.5], [1.0, 0.0], [0.0, 1.0]])
    out = sample_pixel_features(fmap, torch.zeros(3, dtype=torch.int64), uv, torch.tensor([[2, 2]]))
    # 0.375 * 0 + 0.125 * 1 + 0.375 * 2 + 0.125 * 3 = 1.25; then two exact corners.
    assert torch.equal(out, torch.tensor([[1.25], [1.0], [2.0]]))


def test_affine_map_is_reproduced_at_fractional_pixels() -> None:
    """A map affine in feature-cell coordinates samples to the same affine function of (u, v)."""
    hf, wf, w, h = 23, 40, 1600, 900  # feature cells vs original pixels: different resolutions
    ys, xs = torch.meshgrid(torch.arange(hf, dtype=torch.float64), torch.arange(wf, dtype=torch.float64),
                            indexing="ij")
    coef = torch.tensor([[1.0, 0.5, -2.0], [-3.0, 2.0, 0.25]], dtype=torch.float64)  # (C, [const, x, y])
    fmap = (coef[:, 0, None, None] + coef[:, 1, None, None] * xs + coef[:, 2, None, None] * ys)[None]
    uv = torch.tensor([[0.0, 0.0], [1599.0, 899.0], [123.456, 789.25], [800.5, 0.125], [1.5, 898.9]],
                      dtype=torch.float64)
    out = sample_pixel_features(fmap, torch.zeros(5, dtype=torch.int64), uv, torch.tensor([[w, h]]))
    x = uv[:, 0] * (wf - 1) / (w - 1)
    y = uv[:, 1] * (hf - 1) / (h - 1)
    expected = coef[None, :, 0] + coef[None, :, 1] * x[:, None] + coef[None, :, 2] * y[:, None]
    torch.testing.assert_close(out, expected, rtol=0, atol=1e-10)


def test_corners_map_to_corner_cells() -> None:
    fmap = torch.randn(2, 5, 7, 9, generator=torch.Generator().manual_seed(0))
    w, h = 31, 17
    uv = torch.tensor([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]] * 2, dtype=torch.float32)
    slot = torch.tensor([0, 0, 0, 0, 1, 1, 1, 1])
    out = sample_pixel_features(fmap, slot, uv, torch.tensor([[w, h], [w, h]]))
    cells = [(0, 0), (0, 8), (6, 0), (6, 8)] * 2  # (row, column) of each corner
    expected = torch.stack([fmap[s, :, r, c] for s, (r, c) in zip(slot.tolist(), cells)])
    assert torch.equal(out, expected)


def test_many_images_shuffled_pairs_match_reference() -> None:
    gen = torch.Generator().manual_seed(1)
    fmaps = torch.randn(4, 3, 6, 10, generator=gen, dtype=torch.float64)
    sizes = torch.tensor([[20, 12], [64, 36], [11, 7], [1600, 900]])
    slot = torch.tensor([3, 0, 3, 1, 1, 3, 0, 1, 3])  # image 2 has no pairs
    wh = sizes[slot].to(torch.float64)
    uv = torch.rand(len(slot), 2, generator=gen, dtype=torch.float64) * (wh - 1)
    out = sample_pixel_features(fmaps, slot, uv, sizes)
    expected = np.stack([_reference(fmaps[s].numpy(), float(u), float(v), int(w), int(h))
                         for s, (u, v), (w, h) in zip(slot.tolist(), uv, sizes[slot])])
    np.testing.assert_allclose(out.numpy(), expected, rtol=0, atol=1e-12)
    per_pair = sample_pixel_features(fmaps, slot, uv, sizes[slot], size_per="pair")
    assert torch.equal(per_pair, out)


def test_horizontal_flip_samples_the_same_features() -> None:
    """docs/design.md, Frames and the ACPA chain: mirror the image (hence its feature map) and u -> W - 1 - u: same features."""
    gen = torch.Generator().manual_seed(2)
    # Small integers and dyadic positions (W - 1 = 64, wf - 1 = 16) keep every product and sum of
    # the bilinear blend exact, whatever order the mirrored blend adds its four terms in.
    fmaps = torch.randint(-50, 50, (2, 4, 9, 17), generator=gen).to(torch.float32)
    w, h = 65, 33
    sizes = torch.tensor([[w, h], [w, h]])
    slot = torch.tensor([0, 1, 1, 0, 1])
    uv = torch.tensor([[0.0, 0.0], [64.0, 32.0], [10.25, 3.5], [31.75, 20.125], [0.5, 31.0]])
    flipped_uv = torch.stack([(w - 1) - uv[:, 0], uv[:, 1]], dim=1)
    out = sample_pixel_features(fmaps, slot, uv, sizes)
    out_flipped = sample_pixel_features(fmaps.flip(-1), slot, flipped_uv, sizes)
    assert torch.equal(out, out_flipped)

    # Arbitrary values and positions: equal up to float32 rounding (terms added in another order).
    fmaps = torch.randn(2, 4, 9, 17, generator=gen)
    w, h = 640, 360
    uv = torch.rand(50, 2, generator=gen) * torch.tensor([w - 1.0, h - 1.0])
    slot = torch.randint(0, 2, (50,), generator=gen)
    sizes = torch.tensor([[w, h], [w, h]])
    out = sample_pixel_features(fmaps, slot, uv, sizes)
    flipped_uv = torch.stack([(w - 1) - uv[:, 0], uv[:, 1]], dim=1)
    out_flipped = sample_pixel_features(fmaps.flip(-1), slot, flipped_uv, sizes)
    torch.testing.assert_close(out_flipped, out, rtol=0, atol=1e-5)


def test_no_pairs_gives_empty_rows() -> None:
    fmaps = torch.zeros(3, 8, 4, 4)
    out = sample_pixel_features(fmaps, torch.zeros(0, dtype=torch.int64), torch.zeros(0, 2),
                                torch.tensor([[4, 4]] * 3))
    assert out.shape == (0, 8) and out.dtype == torch.float32


def test_gradients_are_the_bilinear_weights() -> None:
    fmaps = torch.zeros(2, 3, 3, 5, requires_grad=True)
    w, h = 9, 5  # feature cell = original pixel / 2; dyadic normalised coordinates, exact weights
    uv = torch.tensor([[3.0, 1.0], [8.0, 4.0]])  # cell (x 1.5, y 0.5) of image 1; last cell of image 0
    out = sample_pixel_features(fmaps, torch.tensor([1, 0]), uv, torch.tensor([[w, h], [w, h]]))
    (out * torch.tensor([[1.0, 2.0, 3.0], [1.0, 1.0, 1.0]])).sum().backward()
    grad = fmaps.grad
    expected = torch.zeros(2, 3, 3, 5)
    expected[1, :, 0:2, 1:3] = 0.25 * torch.tensor([1.0, 2.0, 3.0])[:, None, None]
    expected[0, :, 2, 4] = 1.0
    assert torch.equal(grad, expected)


def test_bad_input_is_rejected() -> None:
    fmaps = torch.zeros(2, 3, 4, 5)
    sizes = torch.tensor([[10, 8], [10, 8]])
    slot = torch.tensor([0, 1])
    with pytest.raises(ValueError, match="inside"):
        sample_pixel_features(fmaps, slot, torch.tensor([[9.5, 0.0], [0.0, 0.0]]), sizes)
    with pytest.raises(ValueError, match="inside"):
        sample_pixel_features(fmaps, slot, torch.tensor([[float("nan"), 0.0], [0.0, 0.0]]), sizes)
    with pytest.raises(ValueError, match=r"slot must lie in \[0, 2\)"):
        sample_pixel_features(fmaps, torch.tensor([0, 2]), torch.zeros(2, 2), sizes)
    with pytest.raises(ValueError, match="int64"):
        sample_pixel_features(fmaps, slot.to(torch.int32), torch.zeros(2, 2), sizes)
    with pytest.raises(ValueError, match=r"orig_size must be \(2, 2\) integer"):
        sample_pixel_features(fmaps, slot, torch.zeros(2, 2), sizes.float())
    with pytest.raises(ValueError, match=r"orig_size must be \(3, 2\) integer \(W, H\) per pair"):
        sample_pixel_features(fmaps, torch.tensor([0, 1, 1]), torch.zeros(3, 2), sizes, size_per="pair")
    with pytest.raises(ValueError, match=">= 2 px"):
        sample_pixel_features(fmaps, slot, torch.zeros(2, 2), torch.tensor([[1, 8], [10, 8]]))
