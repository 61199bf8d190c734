"""Tests of the Lovasz-softmax loss against hand-computed and brute-force values."""

from __future__ import annotations

import itertools

import pytest
import torch

from lcps_model.train.losses import lovasz_grad, lovasz_softmax


def _jaccard_loss(mispredicted: set[int], gt: set[int]) -> float:
    """Berman's set function Delta_J(M) = |M| / |gt ∪ M|."""
    return len(mispredicted) / len(gt | mispredicted) if mispredicted else 0.0


def _lovasz_extension_brute(errors: list[float], gt: set[int]) -> float:
    """Lovasz extension as the integral of the set function over level sets of the errors.

    f(m) = integral_0^1 Delta({i : m_i >= t}) dt, summed exactly piecewise; an independent
    formula from the sorted-gradient one in the implementation.
    """
    levels = sorted(set(errors) | {0.0}, reverse=True)
    total = 0.0
    for hi, lo in itertools.pairwise(levels):
        level_set = {i for i, e in enumerate(errors) if e >= hi}
        total += (hi - lo) * _jaccard_loss(level_set, gt)
    return total


def _brute(probs: torch.Tensor, labels: torch.Tensor, classes: list[int]) -> float:
    per_class = []
    for c in classes:
        gt = {i for i, y in enumerate(labels.tolist()) if y == c}
        errors = [abs(float(i in gt) - float(probs[i, c])) for i in range(len(labels))]
        per_class.append(_lovasz_extension_brute(errors, gt))
    return sum(per_class) / len(per_class)


def test_two_voxel_hand_case():
    # Class 0: errors (0.2, 0.4), sorted voxel 1 (bg) then voxel 0 (fg): grad (1/2, 1/2) -> 0.3.
    # Class 1: errors (0.2, 0.4), sorted voxel 1 (fg) then voxel 0 (bg): grad (1, 0) -> 0.4.
    probs = torch.tensor([[0.8, 0.2], [0.4, 0.6]])
    loss = lovasz_softmax(probs, torch.tensor([0, 1]), ignore_index=None)
    assert torch.isclose(loss, torch.tensor(0.35))


def test_lovasz_grad_hand_case():
    # gt sorted (1, 0, 1): Delta of prefixes 1/2, 2/3, 3/3 -> grad (1/2, 1/6, 1/3).
    g = lovasz_grad(torch.tensor([[1.0], [0.0], [1.0]]))
    assert torch.allclose(g[:, 0], torch.tensor([0.5, 1 / 6, 1 / 3]))


def test_one_hot_probabilities_give_one_minus_iou():
    labels = torch.tensor([1, 1, 2, 2, 2])
    pred = torch.tensor([1, 2, 2, 2, 1])
    probs = torch.nn.functional.one_hot(pred, 3).float()
    # Class 1: pred {0, 4}, gt {0, 1} -> IoU 1/3; class 2: pred {1, 2, 3}, gt {2, 3, 4} -> 2/4.
    expected = ((1 - 1 / 3) + (1 - 2 / 4)) / 2
    assert torch.isclose(lovasz_softmax(probs, labels), torch.tensor(expected))


@pytest.mark.parametrize("seed", range(6))
def test_matches_brute_force_lovasz_extension(seed):
    gen = torch.Generator().manual_seed(seed)
    probs = torch.softmax(torch.randn(3, 3, generator=gen) * 2, dim=1)
    labels = torch.randint(0, 3, (3,), generator=gen)
    present = sorted(set(labels.tolist()))
    got = lovasz_softmax(probs, labels, ignore_index=None, classes="present")
    assert torch.isclose(got, torch.tensor(_brute(probs, labels, present)), atol=1e-6)
    got_all = lovasz_softmax(probs, labels, ignore_index=None, classes="all")
    assert torch.isclose(got_all, torch.tensor(_brute(probs, labels, [0, 1, 2])), atol=1e-6)


def test_ignored_voxels_change_nothing():
    gen = torch.Generator().manual_seed(1)
    probs = torch.softmax(torch.randn(6, 4, generator=gen), dim=1)
    labels = torch.tensor([1, 2, 0, 3, 0, 1])
    base = lovasz_softmax(probs, labels, ignore_index=0)
    changed = probs.clone()
    changed[[2, 4]] = torch.tensor([0.0, 0.0, 0.0, 1.0])
    assert torch.equal(lovasz_softmax(changed, labels, ignore_index=0), base)
    keep = labels != 0
    assert torch.isclose(base, torch.tensor(_brute(probs[keep], labels[keep], [1, 2, 3])))


def test_all_classes_excludes_ignore_and_counts_absent():
    probs = torch.tensor([[0.05, 0.9, 0.05], [0.1, 0.4, 0.5]])
    labels = torch.tensor([1, 1])
    present = lovasz_softmax(probs, labels, classes="present")
    every = lovasz_softmax(probs, labels, classes="all")
    explicit = lovasz_softmax(probs, labels, classes=[1, 2])
    assert torch.isclose(every, explicit)
    assert torch.isclose(present, torch.tensor(_brute(probs, labels, [1])))
    # Absent class 2: every non-empty mispredicted set has Jaccard loss 1 -> max error 0.5.
    assert torch.isclose(present, torch.tensor(0.35))
    assert torch.isclose(every, torch.tensor((0.35 + 0.5) / 2))


def test_empty_and_gradient():
    probs = torch.full((3, 2), 0.5, requires_grad=True)
    loss = lovasz_softmax(probs, torch.zeros(3, dtype=torch.long), ignore_index=0)
    assert loss.item() == 0.0
    loss.backward()
    assert probs.grad is not None and (probs.grad == 0).all()

    logits = torch.randn(5, 3, requires_grad=True, generator=torch.Generator().manual_seed(2))
    loss = lovasz_softmax(torch.softmax(logits, 1), torch.tensor([1, 2, 1, 0, 2]))
    loss.backward()
    assert torch.isfinite(logits.grad).all() and logits.grad.abs().sum() > 0


def test_rejects_bad_arguments():
    with pytest.raises(ValueError, match="classes"):
        lovasz_softmax(torch.rand(2, 2), torch.tensor([0, 1]), classes="some")
    with pytest.raises(ValueError, match="class ids"):
        lovasz_softmax(torch.rand(2, 2), torch.tensor([0, 1]), classes=[5])
    with pytest.raises(ValueError, match="probs"):
        lovasz_softmax(torch.rand(2, 2), torch.tensor([0, 1, 1]))
