"""Every model test starts from the same global torch seed, so module initialisations inside a
test do not depend on which tests ran before it (or on the order pytest picks)."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def _fixed_torch_seed() -> None:
    torch.manual_seed(0)
