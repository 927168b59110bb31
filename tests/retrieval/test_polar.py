"""retrieval.polar: the polar resampling, the circular CNN's equivariance, the azimuth poolings'
invariance, the Cartesian taps, and a polar descriptor trained and reloaded."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from retrieval.descriptor import DescriptorConfig, build_descriptor, build_discriminator
from retrieval.embed import embed_stack, load_descriptor
from retrieval.polar import AzimuthFFT, AzimuthGeM, PolarResample, polar_grid, to_cartesian
from retrieval.train import train_descriptor
from tests.fixtures.descriptor import tiny_config
from toolkit.core.errors import ConfigError
from toolkit.image.stacks import ImageStack
from toolkit.learn.augment import rotate_yaw


def place(seed: int, size: int = 64) -> torch.Tensor:
    """A hand-made BEV ``[1, 1, size, size]``: a few walls and posts about the sensor."""
    rng = np.random.default_rng(seed)
    img = np.zeros((size, size), np.float32)
    for _ in range(6):
        r, c = rng.integers(4, size - 12, 2)
        h, w = (2, rng.integers(6, 14)) if rng.random() < 0.5 else (rng.integers(6, 14), 2)
        img[r : r + h, c : c + w] = rng.uniform(0.3, 1.0)
    for _ in range(8):
        r, c = rng.integers(2, size - 2, 2)
        img[r, c] = rng.uniform(0.3, 1.0)
    return torch.from_numpy(img)[None, None]


def test_polar_grid_puts_forward_at_sector_zero_and_left_at_a_quarter() -> None:
    # 64 x 64 image, 16 rings over r_max = 32 px (2 px each), 16 sectors of 22.5 deg.
    img = torch.zeros(1, 1, 64, 64)
    img[0, 0, 31 - 20, 26:38] = 1.0  # a wall 20.5 px ahead (rows go up = forward)
    img[0, 0, 26:38, 31 - 10] = 0.5  # a wall 10.5 px to the left (columns go left = +y)
    polar = PolarResample(16, 16, oversample=2)(img)[0, 0]
    assert polar.shape == (16, 16)
    # ring of radius 20.5 px: floor(20.5 / 2) = 10; azimuth 0 -> sector 0
    assert polar[10, 0] == polar.max() and polar[10, 0] > 0.5
    # radius 10.5 px -> ring 5; azimuth 90 deg (left, counter-clockwise) -> sector 16 / 4 = 4
    assert polar[5, 4] == polar[:8].max() > 0.25
    grid = polar_grid(64, 64, 16, 16)
    assert grid.shape == (1, 16, 16, 2)
    # ring 0, sector 0: radius 1 px straight ahead -> x = 0, y = -1 / 32 (normalised rows)
    torch.testing.assert_close(grid[0, 0, 0], torch.tensor([0.0, -1.0 / 32]))
    with pytest.raises(ValueError, match="positive sizes"):
        polar_grid(64, 64, 0, 16)
    # inner = 0.5: the rings share radii 16..32 px; ring 0, sector 0 at 16 + 0.5 px ahead
    inner = polar_grid(64, 64, 16, 16, inner=0.5)
    torch.testing.assert_close(inner[0, 0, 0], torch.tensor([0.0, -16.5 / 32]))
    with pytest.raises(ValueError, match="inner must be"):
        polar_grid(64, 64, 16, 16, inner=1.0)


def test_a_quarter_turn_is_a_circular_shift_of_the_polar_image() -> None:
    img = place(0)
    polar = PolarResample(16, 32)(img)
    # rot90 turns the image counter-clockwise on screen: the sensor turned right by 90 deg,
    # so every object's azimuth grows by 90 deg: a shift of 32 / 4 = 8 sectors up.
    turned = PolarResample(16, 32)(torch.rot90(img, 1, (2, 3)))
    torch.testing.assert_close(turned, torch.roll(polar, 8, dims=3))
    torch.testing.assert_close(PolarResample(16, 32)(rotate_yaw(img, -math.pi / 2)), turned)


def polar_descriptor(pooling: str, width: int = 8) -> torch.nn.Module:
    torch.manual_seed(0)
    config = DescriptorConfig(
        backbone="polar", pooling=pooling, width=width, dim=32, polar_rings=16, polar_sectors=32
    )  # type: ignore[arg-type]
    return build_descriptor(config, 1).eval()


@pytest.mark.parametrize("pooling", ["azimuth", "fft", "gem"])
def test_the_cnn_is_shift_equivariant_and_the_descriptor_invariant(pooling: str) -> None:
    g = polar_descriptor(pooling)
    polar = g.backbone.resample(place(1))
    with torch.no_grad():
        final, taps = g.backbone.encode(polar)
        final_s, taps_s = g.backbone.encode(torch.roll(polar, 4, dims=3))
        # azimuth strides 1, 2, 4 at the taps and 4 at the end: 4 sectors in = 4, 2, 1, 1 out
        for tap, tap_s, k in zip(taps, taps_s, (4, 2, 1)):
            torch.testing.assert_close(tap_s, torch.roll(tap, k, dims=3), atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(final_s, torch.roll(final, 1, dims=3), atol=1e-5, rtol=1e-5)
        # a turn by a multiple of the sector angle that the pixel grid holds exactly
        z = g.embed(place(1))
        for k in (1, 2, 3):
            torch.testing.assert_close(
                g.embed(torch.rot90(place(1), k, (2, 3))), z, atol=1e-5, rtol=0
            )


@pytest.mark.parametrize("pooling", ["azimuth", "fft"])
def test_any_turn_stays_nearer_than_other_places(pooling: str) -> None:
    # Untrained, so every descriptor lies near every other; measured against the spread.
    # Turns off the sector grid (10 deg is 0.9 sectors of 11.25 deg) and the azimuth stride
    # (4 sectors) are where the invariance is only approximate: the blur-pool keeps them
    # within 0.6 x the median distance between places (10 deg: 0.2 x, 15 deg: 0.5 x with
    # the azimuth pooling); without it (plain strided convs) 10 deg was 1.1 x.
    g = polar_descriptor(pooling, width=16)
    images = torch.cat([place(s) for s in range(6)])
    with torch.no_grad():
        z = g.embed(images)
        others = float((1 - (z @ z.T)[~torch.eye(6, dtype=torch.bool)]).median())
        for deg in (10.0, 15.0, 45.0, 100.0, 180.0):
            own = 1 - (z * g.embed(rotate_yaw(images, math.radians(deg)))).sum(1)
            assert float(own.max()) < 0.6 * others, (deg, own, others)
    # the Cartesian small backbone has no such property (issue 17 measured 1-2% at 90 deg)
    torch.manual_seed(0)
    small = build_descriptor(DescriptorConfig(width=8, dim=32), 1).eval()
    with torch.no_grad():
        zs = small.embed(images)
        own = 1 - (zs * small.embed(rotate_yaw(images, math.pi / 2))).sum(1)
        others = float((1 - (zs @ zs.T)[~torch.eye(6, dtype=torch.bool)]).median())
    assert float(own.max()) > others


def test_azimuth_poolings_known_values() -> None:
    s = 16
    j = torch.arange(s, dtype=torch.float32)
    # one channel, two rings: 2 + cos(2 pi 3 j / s) and a constant 0.5
    x = torch.stack([2 + torch.cos(2 * math.pi * 3 * j / s), torch.full((s,), 0.5)])[None, None]
    fft = AzimuthFFT(4)(x).reshape(2, 4)
    # |DFT| / s: the mean at frequency 0, half the amplitude at the cosine's frequency 3
    torch.testing.assert_close(
        fft, torch.tensor([[2.0, 0, 0, 0.5], [0.5, 0, 0, 0]]), atol=1e-5, rtol=0
    )
    torch.testing.assert_close(AzimuthFFT(4)(torch.roll(x, 5, dims=3)), AzimuthFFT(4)(x))
    gem = AzimuthGeM(p=1.0)(x)  # p = 1: the mean along azimuth per ring
    torch.testing.assert_close(gem, torch.tensor([[2.0, 0.5]]), atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="frequencies asked"):
        AzimuthFFT(10)(x)


def test_to_cartesian_reads_each_cell_at_its_radius_and_azimuth() -> None:
    rings, sectors = 8, 16
    ring_map = torch.arange(rings, dtype=torch.float32)[:, None].expand(rings, sectors)
    sector_map = torch.arange(sectors, dtype=torch.float32)[None, :].expand(rings, sectors)
    polar = torch.stack([ring_map, sector_map])[None]  # [1, 2, 8, 16]
    out = to_cartesian(polar, (64, 64), (16, 16), (1, 1), rings, sectors)[0]
    assert out.shape == (2, 16, 16)
    # cell (1, 7): centre 4 * (1.5, 7.5) px -> offset (-26, -2) px from the sensor: radius
    # 26.08 px of r_max 32 -> ring coordinate 26.08 / 4 - 0.5 = 6.02; ahead, slightly left
    # (azimuth atan2(2, 26) = 4.4 deg -> sector 0.195)
    assert abs(float(out[0, 1, 7]) - 6.02) < 0.01
    assert abs(float(out[1, 1, 7]) - 0.195) < 0.01
    assert float(out[:, 0, 0].abs().sum()) == 0.0  # the corner lies outside the circle
    # inner = 0.5: cell (1, 7) (radius 26.08 px) -> ring (26.08 - 16) / 2 - 0.5 = 4.54;
    # the cells nearer than 16 px hold nothing
    annulus = to_cartesian(polar, (64, 64), (16, 16), (1, 1), rings, sectors, inner=0.5)[0]
    assert abs(float(annulus[0, 1, 7]) - 4.54) < 0.01
    assert float(annulus[:, 6:10, 6:10].abs().sum()) == 0.0


def test_forward_taps_fit_d_and_feature_maps_are_the_cartesian_taps() -> None:
    g = polar_descriptor("azimuth")
    d = build_discriminator(g.config, g.tap_channels)
    x = torch.rand(2, 1, 48, 80)
    with torch.no_grad():
        _, taps = g(x)
        maps = g.feature_maps(x)
        assert d(taps).shape == (2,)
    assert [tuple(t.shape[2:]) for t in taps] == [(12, 20), (6, 10), (3, 5)]
    assert len(maps) == 3 and all(torch.equal(a, b) for a, b in zip(maps, taps))


def test_configurations_that_do_not_fit_are_refused() -> None:
    with pytest.raises(ValueError, match="does not fit backbone"):
        DescriptorConfig(pooling="azimuth")
    with pytest.raises(ValueError, match="does not fit backbone"):
        DescriptorConfig(backbone="polar", pooling="ring")
    with pytest.raises(ValueError, match="divisible by 4"):  # refused with the config, at parse
        DescriptorConfig(backbone="polar", pooling="fft", polar_sectors=30)
    with pytest.raises(ValueError, match="polar_rings must be an integer >= 8"):
        DescriptorConfig(backbone="polar", pooling="azimuth", polar_rings=4)
    with pytest.raises(ConfigError):
        from retrieval.train_config import descriptor_config

        descriptor_config("polar", model={"polar_rings": 2})


def test_a_polar_descriptor_trains_saves_and_reloads(stack: ImageStack, tmp_path: Path) -> None:
    config = tiny_config(
        model={"backbone": "polar", "pooling": "azimuth", "polar_rings": 8, "polar_sectors": 16}
    )
    result = train_descriptor(stack, tmp_path, config, progress=False)
    model = load_descriptor(result.best_path)
    assert model.config.backbone == "polar" and model.config.polar_sectors == 16
    z = embed_stack(model, stack, np.arange(8), batch_size=4)
    again = embed_stack(load_descriptor(result.best_path), stack, np.arange(8), batch_size=8)
    np.testing.assert_allclose(z, again, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(z, axis=1), 1.0, atol=1e-5)
