"""Official LCPS state dict -> this model's state dict, every tensor accounted for.

Used by ``lcps-convert official`` and by the fixture tests that prove the network computes what
the official one does. The mapping itself is :mod:`lcps_model.convert.official_keys`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import torch
from torch import Tensor

from lcps_model.convert.official_keys import OFFSET_ORIGIN_SHIFT, class_row_permutation, official_key_rules

DDP_PREFIX = "module."


@dataclass(frozen=True)
class ConversionReport:
    """What a conversion did.

    Attributes:
        converted: official keys mapped (each to one or more of ours).
        dropped: official keys (or parts of a packed key) left out because they are provably inert,
            with the reason.
        transformed: official keys whose values were changed, with how.
    """

    converted: tuple[str, ...]
    dropped: tuple[str, ...] = ()
    transformed: tuple[str, ...] = field(default_factory=tuple)

    def summary(self) -> str:
        """One paragraph for a CLI or a log."""
        lines = [f"converted {len(self.converted)} official tensors"]
        lines += [f"  dropped (inert): {d}" for d in self.dropped]
        lines += [f"  transformed: {t}" for t in self.transformed]
        return "\n".join(lines)


def strip_ddp_prefix(state: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """Keys with the ``module.`` prefix of DDP runs removed (keys without it stay as they are)."""
    return {k[len(DDP_PREFIX):] if k.startswith(DDP_PREFIX) else k: v for k, v in state.items()}


def convert_official_state_dict(official: Mapping[str, Tensor], target: Mapping[str, Tensor],
                                source: str = "the official state dict") -> tuple[dict[str, Tensor], ConversionReport]:
    """Map every official tensor onto the keys and layouts of a model of this toolkit.

    Args:
        official: the official ``ptBEVnet.state_dict()`` (with or without ``module.`` prefixes).
        target: ``LCPSNet.state_dict()`` of the model to fill (gives the keys and shapes).
        source: how to name the input in errors (e.g. the checkpoint path).

    Returns:
        (a state dict with exactly ``target``'s keys, :class:`ConversionReport`).

    Raises:
        ValueError: naming every unknown official key, every tensor of ours that no official key
            fills, and every shape mismatch (official key, its shape, our key, our shape).
    """
    state = strip_ddp_prefix(official)
    out: dict[str, Tensor] = {}
    unknown, mismatched = [], []
    dropped, transformed = [], []
    for key, value in state.items():
        rule = official_key_rules(key)
        if rule is None or any(t is not None and t not in target for t in rule.ours):
            unknown.append(key)
            continue
        value = torch.as_tensor(value)
        if rule.transform == "split_qkv":
            parts = value.chunk(3, dim=0) if value.shape[0] % 3 == 0 else ()
            if len(parts) != 3:
                mismatched.append(f"{key} {tuple(value.shape)} (expected 3*E rows: packed q, k, v)")
                continue
            for ours, part in zip(rule.ours, parts):
                if ours is None:
                    dropped.append(f"{key} rows {part.shape[0]}-{2 * part.shape[0]} (key bias: adds q.b_k to "
                                   "every logit of a query, cancelled by the softmax)")
                    continue
                _put(out, mismatched, key, ours, part, target)
            continue
        if rule.transform == "class_rows":
            value = value[class_row_permutation(value.shape[0])]
            transformed.append(f"{key}: class rows [noise, 1..C-1] (official noise row last)")
        elif rule.transform == "offset_bias":
            value = value + OFFSET_ORIGIN_SHIFT
            transformed.append(f"{key}: {OFFSET_ORIGIN_SHIFT:+} cell (offsets from the cell centre, not its corner)")
        _put(out, mismatched, key, rule.ours[0], value, target)
    missing = [k for k in target if k not in out]
    if unknown or missing or mismatched:
        problems = []
        if unknown:
            problems.append(f"{len(unknown)} unknown official key(s): {', '.join(unknown[:8])}"
                            + (" ..." if len(unknown) > 8 else ""))
        if missing:
            problems.append(f"{len(missing)} tensor(s) of the model not in {source}: {', '.join(missing[:8])}"
                            + (" ..." if len(missing) > 8 else ""))
        if mismatched:
            problems.append(f"{len(mismatched)} shape mismatch(es): {'; '.join(mismatched[:8])}")
        raise ValueError(f"{source}: cannot convert to this model: " + "; ".join(problems)
                         + ". Check --dataset and that the file is an official LCPS checkpoint of the full model.")
    report = ConversionReport(converted=tuple(k for k in state if k not in unknown), dropped=tuple(dropped),
                              transformed=tuple(transformed))
    return out, report


def _put(out: dict[str, Tensor], mismatched: list[str], key: str, ours: str, value: Tensor,
         target: Mapping[str, Tensor]) -> None:
    want = target[ours]
    if tuple(value.shape) != tuple(want.shape):
        mismatched.append(f"{key} {tuple(value.shape)} -> {ours} {tuple(want.shape)}")
        return
    out[ours] = value.to(want.dtype).clone()
