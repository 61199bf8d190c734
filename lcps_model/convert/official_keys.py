"""The mapping table from official LCPS state-dict keys to this model's (docs/official-checkpoints.md).

Every official key of ``ptBEVnet.state_dict()`` (official repository at commit f5cea82, without
the ``module.`` prefix of DDP runs) maps to one :class:`KeyRule`: the target key(s) here and the
tensor transform. Three kinds of transform exist:

* ``copy``: same tensor (renames only; spconv weights are ``[C_out, k0, k1, k2, C_in]`` on both
  sides, ``nn.Linear`` / ``nn.Conv2d`` / BatchNorm layouts are torch's);
* ``class_rows``: the semantic logits / pixel classifier rows. Official logit ``i`` is class
  ``i + 1`` and its last row is the noise class; here row 0 is class 0 (ignore / noise) and row
  ``k`` class ``k``. Ours = official rows ``[C - 1, 0, 1, ..., C - 2]``;
* ``offset_bias``: official offsets are measured from the cell's min corner, ours from its centre
  (``lcps_model.train.targets``), so ours = official - 0.5 cell in both channels: the bias shifts;
* ``split_qkv``: ``nn.MultiheadAttention``'s packed ``in_proj_weight`` / ``in_proj_bias`` (rows
  0-E, E-2E, 2E-3E = query, key, value) split into PVP's ``q_proj`` / ``k_proj`` / ``v_proj``. The
  key bias is dropped: it adds ``q . b_k`` to every logit of a query, which the softmax cancels
  (provably inert).

The rules are generated from the model's own structure (widths only change shapes), so one table
serves nuScenes, SemanticKITTI and every fusion row (parts a row lacks have no rule hit).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

OFFSET_ORIGIN_SHIFT = -0.5
"""Ours minus official offset, in cells (min-corner origin -> cell-centre origin)."""

Transform = Literal["copy", "class_rows", "offset_bias", "split_qkv"]


@dataclass(frozen=True)
class KeyRule:
    """Where one official tensor goes.

    Attributes:
        official: the official key (no ``module.`` prefix).
        ours: target key(s) in ``LCPSNet.state_dict()``; three for ``split_qkv`` (q, k, v; the k
            entry of a bias is None: dropped as inert).
        transform: see the module docstring.
    """

    official: str
    ours: tuple[str | None, ...]
    transform: Transform = "copy"


_RES_CONTEXT = {"conv1": "shortcut.0.conv", "bn0": "shortcut.0.norm", "conv1_2": "shortcut.1.conv",
                "bn0_2": "shortcut.1.norm", "conv2": "residual.0.conv", "bn1": "residual.0.norm",
                "conv3": "residual.1.conv", "bn2": "residual.1.norm", "pool": "pool"}
_UP = {"trans_dilao": "pre.conv", "trans_bn": "pre.norm", "up_subm": "up", "conv1": "post.0.conv",
       "bn1": "post.0.norm", "conv2": "post.1.conv", "bn2": "post.1.norm", "conv3": "post.2.conv",
       "bn3": "post.2.norm"}
_RECON = {"conv1": "gates.0.conv", "bn0": "gates.0.norm", "conv1_2": "gates.1.conv", "bn0_2": "gates.1.norm",
          "conv1_3": "gates.2.conv", "bn0_3": "gates.2.norm"}
_HEADS = {"heatmap": "center", "offset": "offset", "instmap": "fog"}
_UNET_BLOCKS = {"inc.conv.1": "inc", "down1.mpconv.1": "down1", "down2.mpconv.1": "down2",
                "down3.mpconv.1": "down3", "up2.conv": "up2", "up3.conv": "up3", "i_up4_center.conv": "up4"}
_SPP = {"spp.spp.spp_bn": "spp.bottleneck", "spp.spp.spp0": "spp.levels.0", "spp.spp.spp1": "spp.levels.1",
        "spp.spp.spp2": "spp.levels.2", "spp.spp.spp_fuse": "spp.fuse"}


def _block(rest: str, table: dict[str, str]) -> str | None:
    """``conv1_2.weight`` -> ``shortcut.1.conv.weight`` through ``table`` (None: unknown module)."""
    module, _, leaf = rest.partition(".")
    return f"{table[module]}.{leaf}" if module in table and leaf else None


def _unet(rest: str) -> str | None:
    """Official ``UNet.network.<rest>`` -> ``center_head.<...>`` (None: unknown)."""
    if rest.startswith("inc.conv.0."):
        return "center_head.inc_norm." + rest[len("inc.conv.0."):]
    if rest.startswith("i_outc_center.conv."):
        return "center_head.out." + rest[len("i_outc_center.conv."):]
    for official, ours in _UNET_BLOCKS.items():
        if rest.startswith(official + "."):
            conv, layer, leaf = (rest[len(official) + 1:].split(".", 2) + ["", ""])[:3]
            if conv in ("conv1", "conv2") and layer in ("0", "1") and leaf:
                j = conv[-1]
                return f"center_head.{ours}.{'conv' + j + '.conv' if layer == '0' else 'bn' + j}.{leaf}"
    return None


def _image_branch(rest: str) -> str | None:
    """Official ``pix_branch.<rest>`` -> ``fusion.image_branch.<...>`` (None: unknown)."""
    head = rest.split(".", 1)[0]
    if head in ("conv1", "bn1") or head.startswith("layer"):
        return "fusion.image_branch.encoder." + rest
    for official, ours in _SPP.items():
        if rest.startswith(official + "."):
            return f"fusion.image_branch.{ours}.{rest[len(official) + 1:]}"
    if head == "upsample":
        return "fusion.image_branch." + rest
    return None


def _generator(rest: str) -> KeyRule | None:
    """Rules of the official ``cylinder_3d_generator.<rest>`` (point MLP, fusion, compression)."""
    key = "cylinder_3d_generator." + rest
    simple = {"PPmodel.": "encoder.point_mlp.net.", "to_128.0.": "encoder.voxel_proj.",
              "fea_compression.0.": "compress.0.", "sara_to_128.0.": "fusion.pair_proj.",
              "atten_fusion.out_proj.": "fusion.pvp.out_proj."}
    for official, ours in simple.items():
        if rest.startswith(official):
            return KeyRule(key, (ours + rest[len(official):],))
    if rest == "pixcls.weight":
        return KeyRule(key, ("fusion.sara.classifier.weight",), "class_rows")
    if rest in ("atten_fusion.in_proj_weight", "atten_fusion.in_proj_bias"):
        leaf = "weight" if rest.endswith("weight") else "bias"
        k = f"fusion.pvp.k_proj.{leaf}" if leaf == "weight" else None
        return KeyRule(key, (f"fusion.pvp.q_proj.{leaf}", k, f"fusion.pvp.v_proj.{leaf}"), "split_qkv")
    if rest.startswith("pix_branch."):
        ours = _image_branch(rest[len("pix_branch."):])
        return None if ours is None else KeyRule(key, (ours,))
    return None


def _segmentor(rest: str) -> KeyRule | None:
    """Rules of the official ``cylinder_3d_spconv_seg.<rest>`` (Cylinder3D trunk and heads)."""
    key = "cylinder_3d_spconv_seg." + rest
    module, _, tail = rest.partition(".")
    ours: str | None = None
    transform: Transform = "copy"
    if module == "downCntx":
        ours = _block(tail, _RES_CONTEXT)
        ours = ours and "backbone.context." + ours
    elif module.startswith("resBlock") and module[8:].isdigit():
        ours = _block(tail, _RES_CONTEXT)
        ours = ours and f"backbone.down.{int(module[8:]) - 2}.{ours}"
    elif module.startswith("upBlock3_ins_") and module[13:] in _HEADS:
        ours = _block(tail, _UP)
        ours = ours and f"{_HEADS[module[13:]]}_decoder.up.{ours}"
    elif module.startswith("upBlock") and module[7:].isdigit():
        ours = _block(tail, _UP)
        ours = ours and f"backbone.up.{int(module[7:])}.{ours}"
    elif module.startswith("ReconNet_ins_") and module[13:] in _HEADS:
        ours = _block(tail, _RECON)
        ours = ours and f"{_HEADS[module[13:]]}_decoder.recon.{ours}"
    elif module == "ReconNet":
        ours = _block(tail, _RECON)
        ours = ours and "backbone.recon." + ours
    elif module == "logits":
        ours, transform = "semantic_head.conv." + tail, "class_rows"
    elif module in ("compress_offset", "compress_instmap"):
        ours = f"{_HEADS[module[9:]]}_head.compress.{tail}"
    elif module in ("logits_offset", "logits_instmap"):
        ours = f"{_HEADS[module[7:]]}_head.conv.conv.{tail}"
        transform = "offset_bias" if module == "logits_offset" and tail == "bias" else "copy"
    return None if ours is None else KeyRule(key, (ours,), transform)


def official_key_rules(official_key: str) -> KeyRule | None:
    """The rule of one official key, or None when the key is not part of the official network.

    Args:
        official_key: a key of the official ``ptBEVnet.state_dict()``, without ``module.``.

    Returns:
        :class:`KeyRule`, or None for an unknown key (callers refuse it, naming it).
    """
    head, _, rest = official_key.partition(".")
    if head == "cylinder_3d_generator":
        return _generator(rest)
    if head == "cylinder_3d_spconv_seg":
        return _segmentor(rest)
    if head == "UNet" and rest.startswith("network."):
        ours = _unet(rest[len("network."):])
        return None if ours is None else KeyRule(official_key, (ours,))
    return None


def class_row_permutation(num_classes: int) -> list[int]:
    """Official rows in our order: ours[k] = official[perm[k]] = ``[C - 1, 0, 1, ..., C - 2]``."""
    return [num_classes - 1, *range(num_classes - 1)]
