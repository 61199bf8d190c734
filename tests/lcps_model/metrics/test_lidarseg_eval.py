"""lidarseg mIoU equals the nuScenes devkit's LidarSegEval protocol (hand-computed cases)."""

from __future__ import annotations

import numpy as np
import pytest

from lcps_model.metrics.lidarseg import LidarsegEvaluator, format_lidarseg

NAMES = ["ignore", "a", "b", "c"]


def test_hand_computed_iou_and_nanmean():
    ev = LidarsegEvaluator(NAMES, 0)
    gt = np.array([1, 1, 1, 2, 2, 0, 0])
    pred = np.array([1, 1, 2, 2, 1, 3, 1])  # the two ignore-GT points (predicted 3 and 1) do not count
    ev.update(pred, gt)
    res = ev.compute()
    # a: TP 2, FP 1 (gt b), FN 1 (-> b): 2/4; b: TP 1, FP 1, FN 1: 1/3; c: empty union -> NaN, left out
    assert res["per_class"] == {"a": pytest.approx(0.5), "b": pytest.approx(1 / 3), "c": None}
    assert res["mIoU"] == pytest.approx((0.5 + 1 / 3) / 2)
    assert "lidarseg mIoU" in format_lidarseg(res)


def test_frames_accumulate_into_one_confusion_matrix():
    one = LidarsegEvaluator(NAMES, 0)
    one.update(np.array([1, 2, 3, 3]), np.array([1, 2, 3, 1]))
    one.update(np.array([1, 1]), np.array([2, 2]))
    both = LidarsegEvaluator(NAMES, 0)
    both.update(np.array([1, 2, 3, 3, 1, 1]), np.array([1, 2, 3, 1, 2, 2]))
    assert one.compute()["per_class"] == both.compute()["per_class"]
    assert one.compute()["frames"] == 2


def test_predictions_of_the_ignore_class_are_refused():
    ev = LidarsegEvaluator(NAMES, 0)
    with pytest.raises(ValueError, match="x.bin: 1 point"):
        ev.update(np.array([0, 1]), np.array([1, 1]), "x.bin")
    with pytest.raises(ValueError, match="before any update"):
        ev.compute()


def test_random_case_against_an_independent_loop():
    rng = np.random.default_rng(3)
    gt = rng.integers(0, 17, 5000)
    pred = rng.integers(1, 17, 5000)
    ev = LidarsegEvaluator([f"c{i}" for i in range(17)], 0)
    ev.update(pred, gt)
    keep = gt != 0
    ious = []
    for c in range(1, 17):
        tp = np.sum((pred == c) & (gt == c) & keep)
        fp = np.sum((pred == c) & (gt != c) & keep)
        fn = np.sum((pred != c) & (gt == c) & keep)
        ious.append(tp / (tp + fp + fn))
    assert ev.compute()["mIoU"] == pytest.approx(float(np.mean(ious)), abs=1e-12)
