"""``--image-weights`` files: the official code's ``resnet18-5c106cde.pth`` layout (torch's legacy .tar
format, no ``num_batches_tracked``) and a torchvision state dict load into the image encoder; any
other file is refused with one line naming it. The files are made here by hand (no downloads)."""

from __future__ import annotations

import io
import os
import pickle
import struct
import tarfile
from collections import OrderedDict
from pathlib import Path

import pytest
import torch

from lcps_model.nn.config import model_preset
from lcps_model.nn.image import ResNet18Encoder
from lcps_model.nn.image.legacy_tar import is_legacy_tar, load_legacy_tar_state_dict
from lcps_model.nn.image.weights import load_resnet18_weights, read_state_dict_file
from lcps_model.nn.network import LCPSNet

_STORAGE = {torch.float32: torch.FloatStorage, torch.int64: torch.LongStorage}
_TENSOR = {torch.float32: torch.FloatTensor, torch.int64: torch.LongTensor}


def save_legacy_tar(state: dict, path: Path, extra_global: object | None = None) -> None:
    """Write ``state`` as torch 0.1's ``torch.save`` did: a tar of ``storages``, ``tensors`` and
    ``pickle``, integer object keys, string persistent ids. ``extra_global`` is pickled into the
    state dict to make a hostile file."""
    keys = {name: 1000 + i for i, name in enumerate(state)}
    storages, tensors = io.BytesIO(), io.BytesIO()
    pickle.dump(len(state), storages, protocol=2)
    pickle.dump(len(state), tensors, protocol=2)
    for name, t in state.items():
        flat = t.detach().contiguous().reshape(-1)
        pickle.dump((keys[name], "cpu", _STORAGE[t.dtype]), storages, protocol=2)
        storages.write(struct.pack("<q", flat.numel()) + flat.numpy().tobytes())
        pickle.dump((keys[name], keys[name], _TENSOR[t.dtype]), tensors, protocol=2)
        stride = t.contiguous().stride()
        tensors.write(struct.pack("<i", t.dim()) + b"\0" * 4 + struct.pack(f"<{t.dim()}q", *t.shape)
                      + struct.pack(f"<{t.dim()}q", *stride) + struct.pack("<q", 0))
    pickle.dump([], storages, protocol=2)

    ids = {id(t): str(keys[name]) for name, t in state.items()}

    class _Pickler(pickle.Pickler):
        def persistent_id(self, obj):
            return ids.get(id(obj)) if isinstance(obj, torch.Tensor) else None

    main = io.BytesIO()
    obj = OrderedDict(state)
    if extra_global is not None:
        obj["extra"] = extra_global
    _Pickler(main, protocol=2).dump(obj)
    with tarfile.open(path, "w:", format=tarfile.PAX_FORMAT) as tar:
        for member, buf in (("storages", storages), ("tensors", tensors), ("pickle", main)):
            info = tarfile.TarInfo(member)
            info.size = len(buf.getvalue())
            tar.addfile(info, io.BytesIO(buf.getvalue()))


def _small_state() -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    return {"conv1.weight": torch.randn(4, 3, 2, 2, generator=g), "bn1.running_mean": torch.randn(4, generator=g),
            "count": torch.tensor(7, dtype=torch.int64), "fc.weight": torch.randn(3, 5, generator=g).t()}


def test_the_hand_made_legacy_tar_file_is_what_torch_reads_and_weights_only_refuses(tmp_path):
    state = _small_state()
    path = tmp_path / "legacy.pth"
    save_legacy_tar(state, path)
    theirs = torch.load(path, weights_only=False)  # torch's own legacy reader on a file made here
    assert list(theirs) == list(state) and all(torch.equal(theirs[k], v) for k, v in state.items())
    with pytest.raises(RuntimeError, match="legacy .tar format"):
        torch.load(path, weights_only=True)
    assert is_legacy_tar(path)
    ours = load_legacy_tar_state_dict(path)
    assert list(ours) == list(state) and all(torch.equal(ours[k], v) for k, v in state.items())
    assert ours["fc.weight"].is_contiguous() and ours["count"].dtype == torch.int64


def test_a_legacy_tar_file_with_other_globals_is_refused_not_run(tmp_path):
    path = tmp_path / "hostile.pth"
    save_legacy_tar(_small_state(), path, extra_global=os.system)
    with pytest.raises(ValueError, match=r"refers to (posix|nt)\.system"):
        load_legacy_tar_state_dict(path)


def _encoder_state(with_batches_tracked: bool) -> dict[str, torch.Tensor]:
    torch.manual_seed(5)
    encoder = ResNet18Encoder()
    for m in encoder.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-1, 1)
            m.running_var.uniform_(0.5, 1.5)
    state = {k: v for k, v in encoder.state_dict().items()
             if with_batches_tracked or not k.endswith("num_batches_tracked")}
    state["fc.weight"] = torch.zeros(1000, 512)
    state["fc.bias"] = torch.zeros(1000)
    return state


@pytest.mark.parametrize("layout", ["official-5c106cde", "torchvision"])
def test_both_file_layouts_load_into_the_image_encoder(tmp_path, layout):
    path = tmp_path / f"resnet18-{layout}.pth"
    if layout == "official-5c106cde":
        state = _encoder_state(with_batches_tracked=False)  # the 2017 file has no num_batches_tracked
        save_legacy_tar(state, path)
    else:
        state = _encoder_state(with_batches_tracked=True)
        torch.save(state, path)
    net = LCPSNet(model_preset("tiny-full"), image_weights=path)
    encoder = net.fusion.image_branch.encoder
    for key, value in encoder.state_dict().items():
        if key in state:
            assert torch.equal(value, state[key]), key
    report = load_resnet18_weights(ResNet18Encoder(), path)
    assert report.ignored == ("fc.bias", "fc.weight")
    assert all(k.endswith("num_batches_tracked") for k in report.kept)
    assert len(report.kept) == (20 if layout == "official-5c106cde" else 0)


def _one_line_refusal(path: Path, *expected: str) -> None:
    with pytest.raises(ValueError) as err:
        load_resnet18_weights(ResNet18Encoder(), path)
    message = str(err.value)
    assert "\n" not in message and str(path) in message and "resnet18-5c106cde.pth" in message, message
    for part in expected:
        assert part in message, message


def test_a_file_that_is_neither_layout_is_refused_with_one_line(tmp_path):
    text = tmp_path / "notes.pth"
    text.write_text("not weights\n")
    _one_line_refusal(text, "cannot be read as a torch state dict")
    nested = tmp_path / "checkpoint.pth"
    torch.save({"state_dict": _small_state()}, nested)
    _one_line_refusal(nested, "not a flat state dict {name: tensor}")
    prefixed = tmp_path / "ddp.pth"
    torch.save({f"module.{k}": v for k, v in _encoder_state(True).items()}, prefixed)
    _one_line_refusal(prefixed, "Missing keys", "unexpected keys", "module.conv1.weight")
    small = tmp_path / "small-legacy.pth"
    save_legacy_tar(_small_state(), small)
    _one_line_refusal(small, "not a torchvision resnet18 state dict")
    assert read_state_dict_file(small).keys() == _small_state().keys()
