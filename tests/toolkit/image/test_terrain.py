"""Heights above a scan's own terrain: known answers on stepped and sloped ground, the flat-ground
identity with the sensor-relative band, holes, refusals, and the truths that follow it."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.fixtures.paste import SENSOR_HEIGHT_M, paste_world
from toolkit.core.config import replace
from toolkit.core.errors import ConfigError
from toolkit.image.bev import BEVConfig, bev_record, cell_indices, mnth_image
from toolkit.image.preprocess import PreprocessConfig
from toolkit.image.terrain import (
    MAX_RISE,
    Terrain,
    above_terrain,
    band_frame,
    cell_percentiles,
    estimate_terrain,
    limit_rise,
)
from toolkit.truth.pasted import truths_pasted

SMALL = BEVConfig(size=16, resolution_m=0.5)  # an 8 m window


def ground_grid(extent_m: float, step_m: float, height: object) -> np.ndarray:
    """float32 ``[N, 4]``: ground points every ``step_m`` over the window plus 2 m each side,
    at ``height(x, y)``."""
    half = extent_m / 2 + 2.0
    c = np.arange(-half + step_m / 2, half, step_m)
    x, y = np.meshgrid(c, c, indexing="ij")
    z = np.vectorize(height)(x, y)
    return np.c_[x.ravel(), y.ravel(), z.ravel(), np.zeros(x.size)].astype(np.float32)


def test_stepped_ground_known_answer() -> None:
    """Ground flat within each 2 m cell and stepping between cells (at most 0.55 m between
    neighbours, within MAX_RISE): objects 1 m above their own cell's ground come out at exactly
    1 m, the ground at 0."""
    cell = 2.0

    def step(x: float, y: float) -> float:
        return float(0.25 * np.floor(x / cell) - 0.3 * np.floor(y / cell) - 1.75)

    ground = ground_grid(SMALL.extent_m, 0.25, step)  # 64 points a cell
    objects = np.array([[1.1, 0.3, step(1.1, 0.3) + 1.0, 0], [-2.9, 3.7, step(-2.9, 3.7) + 1.0, 0]],
                       np.float32)  # fmt: skip
    out = band_frame(np.r_[ground, objects], replace(SMALL, terrain_cell_m=cell))
    np.testing.assert_allclose(out[: len(ground), 2], 0.0, atol=1e-6)
    np.testing.assert_allclose(out[len(ground) :, 2], 1.0, atol=1e-6)
    np.testing.assert_array_equal(out[:, [0, 1, 3]], np.r_[ground, objects][:, [0, 1, 3]])


def test_a_cell_without_ground_takes_its_nearest_estimate() -> None:
    pts = np.r_[np.tile([[0.5, 0.5, -2.0, 0]], (12, 1)), [[4.5, 0.5, 7.0, 0]]].astype(np.float32)
    terrain = estimate_terrain(pts, 8.0, 2.0)
    assert terrain is not None
    assert terrain.below(np.array([[4.5, 0.5], [-30.0, 30.0]])).tolist() == [-2.0, -2.0]
    assert estimate_terrain(pts[:5], 8.0, 2.0) is None  # no cell holds enough points
    few = pts[:5]
    assert above_terrain(few, None) is few  # nothing to stand on: heights as they were


def test_a_wall_without_its_foot_keeps_its_lower_part_in_the_band() -> None:
    """A 2 m cell holding only a wall from 2.5 m up (its foot hidden) does not take the wall as
    its ground: its terrain stays within MAX_RISE x cell of its neighbours' (flat, -1.8 m), so
    the wall's points from 0.5 m above that are in the band."""
    ground = ground_grid(SMALL.extent_m, 0.25, lambda x, y: -1.8)
    ground = ground[
        ~((ground[:, 0] >= 2) & (ground[:, 0] < 4) & (ground[:, 1] >= 0) & (ground[:, 1] < 2))
    ]
    z = np.linspace(0.7, 3.0, 60)  # 2.5-4.8 m above the ground
    wall = np.c_[np.full(60, 3.0), np.full(60, 1.0), z, np.zeros(60)].astype(np.float32)
    terrain = estimate_terrain(np.r_[ground, wall], SMALL.extent_m, 2.0)
    assert terrain is not None
    below = terrain.below(wall[:1])[0]
    assert below == pytest.approx(-1.8 + MAX_RISE * 2.0, abs=1e-6)
    without = limit_rise(np.array([[0.0, 5.0], [0.0, 0.0]]), 0.6)
    np.testing.assert_allclose(without, [[0.0, 0.6], [0.0, 0.0]])


@settings(max_examples=25, deadline=None)
@given(
    height=st.floats(0.5, 3.0),
    cell=st.sampled_from([1.0, 2.0, 4.0]),
    seed=st.integers(0, 2**16),
)
def test_on_flat_ground_the_terrain_band_is_the_sensor_band(
    height: float, cell: float, seed: int
) -> None:
    """Flat ground ``height`` below the sensor: the image above the terrain equals, bit for bit,
    the image of the sensor-relative band with that height as its offset (the definition)."""
    h32 = float(np.float32(height))
    rng = np.random.default_rng(seed)
    ground = ground_grid(SMALL.extent_m, 0.25, lambda x, y: -h32)
    objects = np.c_[rng.uniform(-4, 4, (200, 2)), rng.uniform(-h32, 2.0, 200), np.zeros(200)]
    pts = np.r_[ground, objects.astype(np.float32)]
    terrain = band_frame(pts, replace(SMALL, terrain_cell_m=cell))
    np.testing.assert_array_equal(
        mnth_image(terrain, SMALL), mnth_image(pts, replace(SMALL, height_offset_m=h32))
    )


def test_on_a_slope_an_object_far_up_the_hill_stays_in_the_band() -> None:
    """Ground rising 10% ahead: a 1.2 m pole 20 m ahead stands 2-3.2 m above the ground under
    the sensor (out of the 0.5-1.5 m band) but 0-1.2 m above its own ground (in it)."""
    bev = BEVConfig(size=64, resolution_m=1.0)

    def slope(x: float, y: float) -> float:
        return -1.8 + 0.1 * x

    ground = ground_grid(bev.extent_m, 0.5, slope)
    pole = np.c_[np.full(40, 20.2), np.full(40, 0.3), slope(20.2, 0) + np.linspace(0, 1.2, 40),
                 np.zeros(40)].astype(np.float32)  # fmt: skip
    pts = np.r_[ground, pole]
    r, c, _ = cell_indices(pole[:1], bev.size, bev.resolution_m)
    sensor = mnth_image(pts, replace(bev, height_offset_m=1.8))
    above = mnth_image(band_frame(pts, replace(bev, terrain_cell_m=2.0)), bev)
    assert sensor[r[0], c[0]] == 0 and above[r[0], c[0]] == pytest.approx(0.7, abs=0.05)
    # the ground itself is 0 above its terrain: out of the band everywhere
    assert np.count_nonzero(above) == 1


def test_refusals_and_the_record() -> None:
    for bad in (-1.0, float("nan"), 1e3):
        with pytest.raises(ConfigError, match="terrain_cell_m"):
            BEVConfig(terrain_cell_m=bad)
    assert "terrain_cell_m" not in bev_record(BEVConfig())  # keys made before the field stay
    assert bev_record(BEVConfig(terrain_cell_m=2.0))["terrain_cell_m"] == 2.0
    with pytest.raises(ConfigError, match="no offset"):
        PreprocessConfig(terrain_cell_m=2.0, height_offset_m=1.7)
    with pytest.raises(ConfigError, match="gravity_align"):
        PreprocessConfig(terrain_cell_m=2.0, gravity_align=False)
    bev = PreprocessConfig(terrain_cell_m=2.0).bev(0.0)
    assert bev.terrain_cell_m == 2.0 and bev.height_offset_m == 0.0
    assert isinstance(estimate_terrain(np.zeros((0, 4), np.float32), 8.0, 2.0), type(None))
    assert Terrain(np.zeros((3, 3)), 1.0).below(np.zeros((0, 2))).shape == (0,)


def test_the_pasted_truth_above_flat_ground_marks_the_sensor_bands_cells(tmp_path: Path) -> None:
    """The hand-made pasted world stands on flat ground 1.7 m below the sensor: the truth
    above each scan's terrain marks (nearly) the cells of the sensor-relative band's truth."""
    pasted = paste_world(tmp_path)
    sensor = BEVConfig(size=128, resolution_m=0.3, height_offset_m=SENSOR_HEIGHT_M)
    terrain = replace(sensor, height_offset_m=0.0, terrain_cell_m=2.0)
    a = truths_pasted(pasted, "kitti", "map", "live", [0, 1, 2], sensor)
    b = truths_pasted(pasted, "kitti", "map", "live", [0, 1, 2], terrain)
    for ta, tb in zip(a, b):
        assert ta.changed.sum() > 10
        agree = (ta.changed == tb.changed).mean()
        overlap = (ta.changed & tb.changed).sum() / ta.changed.sum()
        assert agree > 0.999 and overlap > 0.9


def test_a_model_for_another_terrain_cell_is_refused() -> None:
    from toolkit.learn.inputs import check_inputs

    made = {"bev": bev_record(BEVConfig(terrain_cell_m=2.0))}
    check_inputs(made, made, "model", "stacks")
    with pytest.raises(ConfigError, match="terrain_cell_m 2.0.*has 4.0"):
        check_inputs(made, {"bev": bev_record(BEVConfig(terrain_cell_m=4.0))}, "model", "stacks")


def test_preprocess_suggests_the_terrain_band_on_sloped_ground(
    shared_path: Callable[[str], Path], tiny_world: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """BALM's sampled scans see the ground under the sensor 1.5 m apart (sloped): the height
    estimate says so and names the flag; the simulated world's (0.05 m) says nothing."""
    from toolkit.datasets import open_session
    from toolkit.image.preprocess import estimate_height_offset

    balm = open_session("pcd", shared_path("balm_realworld_subset"), "scans")
    with caplog.at_level(logging.WARNING, logger="toolkit.image.preprocess"):
        estimate_height_offset(balm)
        sim = estimate_height_offset(open_session("nclt", tiny_world, "2012-01-22"))
    warned = [r.getMessage() for r in caplog.records]
    assert len(warned) == 1 and "scans" in warned[0] and "--terrain-cell-m" in warned[0]
    assert sim == pytest.approx(0.5, abs=0.1)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**16),
    q=st.sampled_from([5.0, 10.0, 50.0, 97.0]),
    min_count=st.integers(1, 12),
)
def test_cell_percentiles_equal_numpy_cell_by_cell(seed: int, q: float, min_count: int) -> None:
    rng = np.random.default_rng(seed)
    cell = rng.integers(0, 30, 400)
    z = np.round(rng.normal(0, 2, 400), 1)  # ties within cells
    cells, values = cell_percentiles(cell, z, q, min_count)
    expect = {c: np.percentile(z[cell == c], q) for c in np.unique(cell)
              if (cell == c).sum() >= min_count}  # fmt: skip
    assert cells.tolist() == sorted(expect)
    assert values.tolist() == [expect[c] for c in cells.tolist()]
