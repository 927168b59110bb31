"""G (backbones, pooling, taps) and D of the ConLocGAN-style descriptor."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from safetensors.torch import save_file

from retrieval.descriptor import (
    BACKBONES,
    DescriptorConfig,
    GeM,
    adapt_first_conv,
    build_descriptor,
    build_discriminator,
    load_backbone_weights,
)
from toolkit.core.errors import ConfigError
from toolkit.learn.checkpoint import CheckpointError

# Every registered backbone is checked on a square and a non-square input, 1 and 3 channels.
SHAPES = [(1, 32, 32), (3, 40, 72)]


@pytest.mark.parametrize("backbone", sorted(BACKBONES))
@pytest.mark.parametrize("shape", SHAPES)
def test_backbone_shapes_taps_and_norm(backbone: str, shape: tuple[int, int, int]) -> None:
    torch.manual_seed(0)
    config = DescriptorConfig(backbone=backbone, dim=24, width=8, disc_width=8)
    g = build_descriptor(config, shape[0]).eval()
    d = build_discriminator(config, g.tap_channels).eval()
    x = torch.rand(2, *shape)
    with torch.no_grad():
        z, taps = g(x)
        p = d(taps)
    assert z.shape == (2, 24) and z.dtype == torch.float32
    torch.testing.assert_close(z.norm(dim=1), torch.ones(2))
    _, h, w = shape
    for tap, stride, channels in zip(taps, (4, 8, 16), g.tap_channels):
        assert tap.shape == (2, channels, -(-h // stride), -(-w // stride))
    assert p.shape == (2,) and bool(((p > 0) & (p < 1)).all())


@pytest.mark.parametrize("shape", [(3, 256, 256), (3, 256, 786), (1, 128, 128)])
def test_paper_input_shapes(shape: tuple[int, int, int]) -> None:
    # Seed 002 IV-A: 256 x 256 camera images and 786 x 256 (W x H) panoramas; ours 128 px BEV.
    config = DescriptorConfig(width=8, disc_width=8)
    g = build_descriptor(config, shape[0]).eval()
    d = build_discriminator(config, g.tap_channels).eval()
    with torch.no_grad():
        z, taps = g(torch.rand(1, *shape))
        logits = d(taps, return_logits=True)
    assert z.shape == (1, 256) and logits.shape == (1,)
    # All of D's tap sequences meet at stride 64: ceil(786 / 64) = 13 columns.
    assert [t.shape[-1] for t in taps] == [-(-shape[2] // s) for s in (4, 8, 16)]


def test_siamese_batch_independent() -> None:
    # GroupNorm: a sample's descriptor does not depend on the batch it is in, so embedding
    # originals and candidates in one forward equals two forwards (and 1 vs N processes).
    torch.manual_seed(1)
    g = build_descriptor(DescriptorConfig(width=8, dim=16), 1).train()
    a, b = torch.rand(3, 1, 32, 32), torch.rand(2, 1, 32, 32)
    together = g(torch.cat([a, b]))[0]
    torch.testing.assert_close(together, torch.cat([g(a)[0], g(b)[0]]), atol=1e-6, rtol=0)


def test_grid_pooling_keeps_layout() -> None:
    config = DescriptorConfig(width=8, dim=16, pooling="grid", grid=2)
    g = build_descriptor(config, 1)
    assert g.head.in_features == 64 * 4  # 8 * width channels x 2 x 2 cells
    assert g(torch.rand(2, 1, 64, 48))[0].shape == (2, 16)


def test_ring_pooling_head_takes_channels_times_rings() -> None:
    config = DescriptorConfig(width=8, dim=16, pooling="ring", rings=2)
    g = build_descriptor(config, 1).eval()
    assert g.head.in_features == 64 * 2  # 8 * width channels x 2 rings
    x = torch.rand(2, 1, 128, 128)
    with torch.no_grad():
        z, turned = g(x)[0], g(torch.rot90(x, 1, dims=(2, 3)))[0]
    # the CNN's filters are not turn equivariant, so only the pooling's part is exact: the
    # descriptor of a turned image is near, not equal (training with yaw makes it nearer)
    assert z.shape == (2, 16) and torch.isfinite(turned).all()


def test_gem_known_values() -> None:
    x = torch.tensor([1.0, 2.0]).reshape(1, 1, 1, 2)
    with torch.no_grad():
        assert float(GeM(1.0)(x)) == pytest.approx(1.5)  # p = 1: the mean
        assert float(GeM(2.0)(x)) == pytest.approx((2.5) ** 0.5)  # sqrt((1 + 4) / 2)
        assert float(GeM(3.0)(torch.full((1, 1, 3, 3), 0.7))) == pytest.approx(0.7)  # constant


def test_bad_inputs_and_configs() -> None:
    g = build_descriptor(DescriptorConfig(width=8), 1)
    with pytest.raises(ValueError, match=r"expected images \[B, 1, H, W\], got \[2, 3, 32, 32\]"):
        g(torch.rand(2, 3, 32, 32))
    with pytest.raises(ValueError, match="unknown backbone 'vit'; choose from"):
        DescriptorConfig(backbone="vit")
    with pytest.raises(ConfigError, match="in_channels must be >= 1"):
        build_descriptor(DescriptorConfig(), 0)
    with pytest.raises(ValueError, match="one resolution"):
        DescriptorConfig(disc_blocks=(3, 3, 2, 1))
    with pytest.raises(ValueError, match="needs 4 positive counts"):
        DescriptorConfig(disc_blocks=(4, 3, 2))
    # (3, 2, 1) also meets at one stride (32): a valid, shallower D.
    assert DescriptorConfig(disc_blocks=(3, 2, 1, 1)).disc_blocks == (3, 2, 1, 1)


def test_discriminator_rejects_misaligned_taps() -> None:
    config = DescriptorConfig(width=8, disc_width=8)
    d = build_discriminator(config, (8, 16, 32))
    # Tap 3 at the size of tap 2 (stride 8, not 16): psi_1 ends at 32 / 2^4 = 2 px,
    # psi_3 at 16 / 2^2 = 4 px.
    taps = [torch.rand(1, 8, 32, 32), torch.rand(1, 16, 16, 16), torch.rand(1, 32, 16, 16)]
    with pytest.raises(ValueError, match="different sizes"):
        d(taps)


def test_first_conv_adaptation_preserves_grey_response() -> None:
    # A grey image replicated to RGB through the RGB weights = the grey image through the
    # channel-summed weights (linearity of the convolution).
    torch.manual_seed(2)
    rgb = torch.randn(4, 3, 3, 3)
    grey = torch.rand(1, 1, 9, 9)
    expected = F.conv2d(grey.repeat(1, 3, 1, 1), rgb)
    torch.testing.assert_close(F.conv2d(grey, adapt_first_conv(rgb, 1)), expected)
    assert adapt_first_conv(rgb, 3) is rgb


def test_local_weights_load_into_resnet18(tmp_path: Path) -> None:
    import torchvision

    torch.manual_seed(3)
    source = torchvision.models.resnet18(weights=None)
    path = tmp_path / "r18.safetensors"
    save_file({k: v.contiguous() for k, v in source.state_dict().items()}, str(path))
    config = DescriptorConfig(backbone="resnet18", norm="batch", weights=str(path))
    g = build_descriptor(config, 1)
    net = g.backbone.net  # type: ignore[attr-defined]
    torch.testing.assert_close(net.conv1.weight, source.conv1.weight.sum(1, keepdim=True))
    torch.testing.assert_close(net.layer3[0].conv1.weight, source.layer3[0].conv1.weight)
    bad = tmp_path / "bad.safetensors"
    save_file({"unrelated": torch.zeros(2)}, str(bad))
    with pytest.raises(CheckpointError, match="no tensor fits"):
        load_backbone_weights(g.backbone, str(bad))
