"""Image branch: torchvision-compatible ResNet-18, weight loading, SwiftNet contract, normalisation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from lcps_model.nn.image import (
    IMAGENET_MEAN_RGB,
    IMAGENET_STD_RGB,
    ResNet18Encoder,
    SwiftNetResNet18,
    load_resnet18_weights,
    normalize_images,
)


def _bn(name: str, c: int) -> list[tuple[str, tuple[int, ...]]]:
    return [(f"{name}.{p}", (c,)) for p in ("weight", "bias", "running_mean", "running_var")]


def _block(name: str, c_in: int, c: int, downsample: bool) -> list[tuple[str, tuple[int, ...]]]:
    keys = [(f"{name}.conv1.weight", (c, c_in, 3, 3)), *_bn(f"{name}.bn1", c),
            (f"{name}.conv2.weight", (c, c, 3, 3)), *_bn(f"{name}.bn2", c)]
    if downsample:
        keys += [(f"{name}.downsample.0.weight", (c, c_in, 1, 1)), *_bn(f"{name}.downsample.1", c)]
    return keys


# torchvision resnet18().state_dict() without the 20 num_batches_tracked buffers (as in the released
# ImageNet files), written out from torchvision's definition, independently of lcps_model.nn.image.
TORCHVISION_RESNET18 = dict(
    [("conv1.weight", (64, 3, 7, 7)), *_bn("bn1", 64)]
    + _block("layer1.0", 64, 64, False) + _block("layer1.1", 64, 64, False)
    + _block("layer2.0", 64, 128, True) + _block("layer2.1", 128, 128, False)
    + _block("layer3.0", 128, 256, True) + _block("layer3.1", 256, 256, False)
    + _block("layer4.0", 256, 512, True) + _block("layer4.1", 512, 512, False)
    + [("fc.weight", (1000, 512)), ("fc.bias", (1000,))]
)
BN_NAMES = sorted({k.rsplit(".", 1)[0] for k in TORCHVISION_RESNET18 if k.endswith("running_mean")})


def _random_state_dict(seed: int, with_batches_tracked: bool) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    state = {k: torch.randn(shape, generator=gen) for k, shape in TORCHVISION_RESNET18.items()}
    for k in state:
        if k.endswith("running_var"):
            state[k] = state[k].abs() + 0.5
    if with_batches_tracked:
        state.update({f"{bn}.num_batches_tracked": torch.tensor(7) for bn in BN_NAMES})
    return state


def test_key_table_is_resnet18() -> None:
    assert len(TORCHVISION_RESNET18) == 102
    assert len(BN_NAMES) == 20
    assert sum(int(np.prod(s)) for k, s in TORCHVISION_RESNET18.items()
               if "running" not in k) == 11_689_512  # torchvision's resnet18 parameter count


@pytest.mark.parametrize("stem_stride", [1, 2])
def test_encoder_names_and_shapes_match_torchvision(stem_stride: int) -> None:
    state = ResNet18Encoder(stem_stride).state_dict()
    expected = {k: s for k, s in TORCHVISION_RESNET18.items() if not k.startswith("fc.")}
    got = {k: tuple(v.shape) for k, v in state.items() if not k.endswith("num_batches_tracked")}
    assert got == expected
    assert sorted(k for k in state if k.endswith("num_batches_tracked")) == \
        sorted(f"{bn}.num_batches_tracked" for bn in BN_NAMES)


@pytest.mark.parametrize("stem_stride,with_batches_tracked", [(1, False), (1, True), (2, False)])
def test_load_resnet18_weights_copies_every_tensor(tmp_path: Path, stem_stride: int,
                                                   with_batches_tracked: bool) -> None:
    state = _random_state_dict(0, with_batches_tracked)
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    model = SwiftNetResNet18(stem_stride=stem_stride)
    spp_before = {k: v.clone() for k, v in model.spp.state_dict().items()}
    report = load_resnet18_weights(model, path)
    encoder_state = model.encoder.state_dict()
    for key, value in state.items():
        if key.startswith("fc."):
            continue
        assert torch.equal(encoder_state[key], value), key
    assert report.ignored == ("fc.bias", "fc.weight")
    assert len(report.loaded) == (120 if with_batches_tracked else 100)
    tracked = tuple(sorted(f"{b}.num_batches_tracked" for b in BN_NAMES))
    assert report.kept == (() if with_batches_tracked else tracked)
    assert all(torch.equal(v, model.spp.state_dict()[k]) for k, v in spp_before.items())


def test_load_resnet18_weights_errors(tmp_path: Path) -> None:
    model = SwiftNetResNet18()
    with pytest.raises(FileNotFoundError, match="nothing is downloaded"):
        load_resnet18_weights(model, tmp_path / "absent.pth")

    missing = _random_state_dict(1, False)
    del missing["layer3.1.conv2.weight"]
    missing["layer5.0.conv1.weight"] = torch.zeros(1)
    torch.save(missing, tmp_path / "missing.pth")
    with pytest.raises(ValueError, match=r"Missing keys \(1\): layer3.1.conv2.weight.*unexpected keys \(1\): "
                                         r"layer5.0.conv1.weight"):
        load_resnet18_weights(model, tmp_path / "missing.pth")

    wrong = _random_state_dict(2, False)
    wrong["conv1.weight"] = torch.zeros(64, 3, 3, 3)
    torch.save(wrong, tmp_path / "wrong.pth")
    with pytest.raises(ValueError, match=r"conv1.weight \(64, 3, 3, 3\) \(expected \(64, 3, 7, 7\)\)"):
        load_resnet18_weights(model, tmp_path / "wrong.pth")

    torch.save([torch.zeros(1)], tmp_path / "list.pth")
    with pytest.raises(ValueError, match="flat state dict"):
        load_resnet18_weights(model, tmp_path / "list.pth")

    with pytest.raises(TypeError, match="ResNet18Encoder"):
        load_resnet18_weights(torch.nn.Linear(1, 1), tmp_path / "wrong.pth")


def test_sizes_at_official_resolution() -> None:
    """Paper appendix A: 640 x 360 input -> stages 320x180, 160x90, 80x45, 40x23; output at stride 2."""
    with torch.device("meta"):  # shapes only: no initialisation, no compute
        model = SwiftNetResNet18()
    images = torch.empty(2, 3, 360, 640, device="meta")
    skips = model.encoder(images)
    assert [tuple(s.shape[1:]) for s in skips] == [(64, 180, 320), (128, 90, 160), (256, 45, 80), (512, 23, 40)]
    assert tuple(model(images).shape) == (2, 128, 180, 320)
    assert model.output_size(360, 640) == (180, 320) and model.output_stride == 2
    with torch.device("meta"):
        torchvision_stem = SwiftNetResNet18(stem_stride=2)
    assert torchvision_stem.output_size(900, 1600) == (225, 400)
    assert tuple(torchvision_stem(torch.empty(1, 3, 900, 1600, device="meta")).shape) == (1, 128, 225, 400)


@pytest.fixture(scope="module")
def small_model() -> SwiftNetResNet18:
    return SwiftNetResNet18(generator=torch.Generator().manual_seed(0))


def test_forward_contract_and_gradients(small_model: SwiftNetResNet18) -> None:
    gen = torch.Generator().manual_seed(3)
    images = torch.randn(2, 3, 32, 48, generator=gen)
    small_model.train()
    small_model.zero_grad(set_to_none=True)
    out = small_model(images)
    assert out.shape == (2, 128, 16, 24) and out.dtype == torch.float32
    assert torch.isfinite(out).all()
    out.sum().backward()
    no_grad = [n for n, p in small_model.named_parameters()
               if p.grad is None or not torch.isfinite(p.grad).all() or not p.grad.abs().sum() > 0]
    assert no_grad == []


@pytest.mark.parametrize("stem_stride,h,w", [(1, 33, 47), (1, 18, 25), (2, 33, 47)])
def test_odd_sizes(stem_stride: int, h: int, w: int) -> None:
    model = SwiftNetResNet18(out_channels=32, spp_channels=24, stem_stride=stem_stride,
                             generator=torch.Generator().manual_seed(1))
    images = torch.randn(1, 3, h, w, generator=torch.Generator().manual_seed(4))
    with torch.no_grad():
        out = model.eval()(images)
    stride = 2 * stem_stride
    assert tuple(out.shape) == (1, 32, *model.output_size(h, w))
    assert model.output_size(h, w) == (-(-h // stride), -(-w // stride))
    assert torch.isfinite(out).all()


def test_eval_deterministic_and_batch_independent(small_model: SwiftNetResNet18) -> None:
    images = torch.randn(3, 3, 24, 40, generator=torch.Generator().manual_seed(5))
    small_model.eval()
    with torch.no_grad():
        first = small_model(images)
        second = small_model(images)
        alone = small_model(images[1:2])
    assert torch.equal(first, second)
    torch.testing.assert_close(alone[0], first[1], rtol=1e-4, atol=1e-5)


def test_forward_rejects_bad_images(small_model: SwiftNetResNet18) -> None:
    with pytest.raises(ValueError, match=r"\(S, 3, h, w\) float"):
        small_model(torch.zeros(1, 4, 32, 32))
    with pytest.raises(ValueError, match="normalize_images"):
        small_model(torch.zeros(1, 3, 32, 32, dtype=torch.uint8))


def test_normalize_images_hand_values_and_layouts() -> None:
    rgb = np.zeros((2, 4, 5, 3), dtype=np.uint8)  # NHWC
    rgb[0, 1, 2] = (255, 0, 51)
    out = normalize_images(rgb, layout="NHWC")
    assert out.shape == (2, 3, 4, 5) and out.dtype == torch.float32 and out.is_contiguous()
    expected = [(1.0 - 0.485) / 0.229, (0.0 - 0.456) / 0.224, (0.2 - 0.406) / 0.225]
    torch.testing.assert_close(out[0, :, 1, 2], torch.tensor(expected), rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(out[1, :, 0, 0], -torch.tensor(IMAGENET_MEAN_RGB) / torch.tensor(IMAGENET_STD_RGB))

    nchw = torch.from_numpy(rgb).permute(0, 3, 1, 2).contiguous()
    assert torch.equal(normalize_images(nchw, layout="NCHW"), out)
    bgr = rgb[..., ::-1]
    assert torch.equal(normalize_images(bgr, layout="NHWC", channel_order="BGR"), out)


def test_normalize_images_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="uint8"):
        normalize_images(torch.zeros(1, 3, 4, 4), layout="NCHW")
    with pytest.raises(ValueError, match="3 colour channels"):
        normalize_images(torch.zeros(1, 4, 4, 3, dtype=torch.uint8), layout="NCHW")
    with pytest.raises(ValueError, match="layout"):
        normalize_images(torch.zeros(1, 3, 4, 4, dtype=torch.uint8), layout="CHW")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="layout"):
        normalize_images(torch.zeros(1, 3, 4, 4, dtype=torch.uint8))  # type: ignore[call-arg]
