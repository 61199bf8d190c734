"""Checkpoints of the old head layout, and weights that do not fit, are refused with a message."""

import dataclasses

import pytest
import torch
from typer.testing import CliRunner

from lcps_model.nn.config import model_preset
from lcps_model.nn.network import LCPSNet
from lcps_model.train.checkpoint import CHECKPOINT_FORMAT, load_model, save_checkpoint


def _state(net, **kw):
    return {"model": net.state_dict(), "model_config": dataclasses.asdict(net.cfg),
            "classes": {"names": ["ignore"] + [f"c{i}" for i in range(16)], "things": list(range(1, 11)),
                        "ignore_index": 0}, **kw}


def test_format_1_checkpoint_names_the_old_heads(tmp_path):
    net = LCPSNet(model_preset("tiny"))
    old = {k: v for k, v in net.state_dict().items() if not k.startswith(("center_", "offset_"))}
    old["center_head.net.0.conv.weight"] = torch.zeros(16, 32, 3, 3)
    cfg = {**dataclasses.asdict(net.cfg), "bev_head_channels": [16]}
    for key in ("bev_unet_channels", "bev_center_channels", "bev_compress_channels"):
        cfg.pop(key)
    path = tmp_path / "old.pt"
    torch.save({"format": 1, "model": old, "model_config": cfg}, path)
    with pytest.raises(ValueError, match=r"old\.pt: an LCPS checkpoint of format 1, with the old BEV heads.*"
                                         r"center_decoder \+ BEV U-Net"):
        load_model(path)
    from cli.eval import app
    result = CliRunner().invoke(app, ["shards", str(path), str(tmp_path)])
    assert result.exit_code != 0 and "format 1" in result.output and "Traceback" not in result.output


def test_weights_that_do_not_fit_are_listed(tmp_path):
    net = LCPSNet(model_preset("tiny"))
    state = _state(net)
    state["model"] = {k: v for k, v in state["model"].items() if not k.startswith("center_head.")}
    state["model"]["semantic_head.conv.weight"] = torch.zeros(3, 3, 3, 3, 32)
    save_checkpoint(tmp_path / "bad.pt", state)
    with pytest.raises(ValueError, match=r"bad\.pt: the weights do not fit.*missing: center_head\..*"
                                         r"shape mismatch: semantic_head\.conv\.weight"):
        load_model(tmp_path / "bad.pt")
    assert CHECKPOINT_FORMAT == 2
