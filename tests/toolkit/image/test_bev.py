"""MNTH BEV images: bit-exact against a per-point loop, known answers, invariants, errors."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit.core.config import from_dict, to_dict
from toolkit.core.errors import ConfigError
from toolkit.image.bev import (
    PRESETS,
    BEVConfig,
    _float32_threshold,
    cell_centers,
    cell_indices,
    mnth_image,
    preset,
)

f32 = np.float32
KITTI09 = "kitti09_seq09_f3_f10-14/velodyne"
BALM = "balm_realworld_subset/scans"
#: KITTI odometry devkit: the HDL-64E sits ~1.73 m above the road.
KITTI_HEIGHT_M = 1.73
#: A small grid with binary-exact numbers: 8 px of 0.5 m, window [0.5, 1.5] m.
SMALL = BEVConfig(size=8, resolution_m=0.5)


def reference_mnth(points: np.ndarray, config: BEVConfig) -> np.ndarray:
    """The module docstring's definition, one point at a time (float32 scalar operations)."""
    size = config.size
    image = np.zeros((size, size), dtype=np.float32)
    offset, z_min, z_max = f32(config.height_offset_m), f32(config.z_min_m), f32(config.z_max_m)
    res, half = f32(config.resolution_m), f32(size / 2)
    for x, y, z in np.asarray(points, dtype=np.float32)[:, :3]:
        h = z + offset
        if not z_min <= h <= z_max:
            continue
        u = half - x / res
        w = half - y / res
        if not (0 <= u < size and 0 <= w < size):
            continue
        i, j = math.floor(u), math.floor(w)
        image[i, j] = max(image[i, j], (h - z_min) / (z_max - z_min))
    return image


def kitti_scan(shared_path: Callable[[str], Path], frame: int) -> np.ndarray:
    path = shared_path(KITTI09) / f"{frame:06d}.bin"
    return np.fromfile(path, dtype="<f4").reshape(-1, 4)


# ----------------------------------------------------------------------------- reference


@pytest.mark.parametrize("name", sorted(PRESETS))
@pytest.mark.parametrize("frame", [10, 14])
def test_matches_per_point_reference_on_kitti(
    shared_path: Callable[[str], Path], name: str, frame: int
) -> None:
    points = kitti_scan(shared_path, frame)
    config = preset(name, height_offset_m=KITTI_HEIGHT_M)
    full = mnth_image(points, config)
    assert full.shape == (config.size, config.size) and full.dtype == np.float32
    assert np.count_nonzero(full) > 100  # the window catches cars, walls, trunks
    sub = points[frame % 6 :: 6]  # ~21k points keeps the Python loop at a fraction of a second
    assert np.array_equal(mnth_image(sub, config), reference_mnth(sub, config))


def test_matches_per_point_reference_on_balm_pcd(shared_path: Callable[[str], Path]) -> None:
    o3d = pytest.importorskip("open3d")
    cloud = o3d.t.io.read_point_cloud(str(shared_path(BALM) / "full40.pcd"))
    xyz = cloud.point.positions.numpy()[::4]  # [N, 3] input, ~22k points
    assert xyz.shape[1] == 3
    config = BEVConfig(size=96, resolution_m=0.25, height_offset_m=1.0)
    image = mnth_image(xyz, config)
    assert np.count_nonzero(image) > 100
    assert np.array_equal(image, reference_mnth(xyz, config))


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(-10, 10), st.integers(-10, 10), st.integers(-8, 40), st.floats(-1, 1)
        ),
        min_size=1,
        max_size=60,
    ),
    st.sampled_from([0.0, 0.25, 1.73]),
)
def test_matches_reference_on_cell_and_window_edges(
    cells: list[tuple[int, int, int, float]], offset: float
) -> None:
    # x, y on multiples of the pixel (every point on an edge), z on a 0.05 m grid that hits
    # both window ends, sometimes nudged by a fraction of a pixel.
    config = BEVConfig(size=16, resolution_m=0.3, height_offset_m=offset)
    pts = np.array(
        [
            (f32(i) * f32(0.3), f32(j) * f32(0.3) + f32(nudge * 0.01), f32(k * 0.05) - f32(offset))
            for i, j, k, nudge in cells
        ],
        dtype=np.float32,
    )
    assert np.array_equal(mnth_image(pts, config), reference_mnth(pts, config))


# ----------------------------------------------------------------------------- known values


def test_known_pixels_and_values() -> None:
    # SMALL: u = 4 - x / 0.5, w = 4 - y / 0.5, v = (z - 0.5) / 1.0.
    pts = np.array(
        [
            [0.25, 0.25, 1.0],  # u = w = 3.5 -> (3, 3), v = 0.5
            [1.0, -0.5, 1.5],  # on edges: u = 2.0 -> row 2, w = 5.0 -> col 5; z = z_max kept, v = 1
            [1.9, 1.9, 0.75],  # u = w = 0.2 -> (0, 0), v = 0.25
            [1.9, 1.9, 0.7],  # same cell, lower: the max (0.25) stays
            [-1.75, 0.75, 1.25],  # u = 7.5 -> row 7, w = 2.5 -> col 2, v = 0.75
        ],
        dtype=np.float32,
    )
    expected = np.zeros((8, 8), dtype=np.float32)
    expected[3, 3], expected[2, 5], expected[0, 0], expected[7, 2] = 0.5, 1.0, 0.25, 0.75
    assert np.array_equal(mnth_image(pts, SMALL), expected)


def test_height_window_is_inclusive_and_exact() -> None:
    above = np.nextafter(f32(1.5), f32(2))
    below = np.nextafter(f32(0.5), f32(0))
    pts = np.array(
        [
            [0.25, 0.25, 1.5],  # exactly z_max: kept, v = 1
            [0.25, -0.25, above],  # one ulp above z_max: dropped
            [-0.25, 0.25, below],  # one ulp below z_min: dropped (kept it would be negative)
            [-0.25, -0.25, 0.4],  # below the window
            [0.75, 0.75, 9.0],  # above the window
        ],
        dtype=np.float32,
    )
    image = mnth_image(pts, SMALL)
    assert image[3, 3] == 1.0
    assert np.count_nonzero(image) == 1 and image.min() == 0.0


def test_height_offset_shifts_the_window() -> None:
    # offset 0.25: z = 0.75 -> h = 1.0 -> v = 0.5; z = 1.4 -> h = 1.65 > 1.5 dropped.
    config = BEVConfig(size=8, resolution_m=0.5, height_offset_m=0.25)
    pts = np.array([[0.25, 0.25, 0.75], [0.75, 0.75, 1.4]], dtype=np.float32)
    image = mnth_image(pts, config)
    assert image[3, 3] == 0.5 and np.count_nonzero(image) == 1


def test_points_outside_the_image_are_dropped() -> None:
    # u = 4 - x/0.5: x = 2.0 -> u = 0 (row 0, kept); x = 2.01 -> u < 0; y = -2.0 -> w = 8 = size.
    pts = np.array([[2.0, 0.25, 1.0], [2.01, 0.25, 1.0], [0.25, -2.0, 1.0], [1e30, 0, 1]], "f4")
    image = mnth_image(pts, SMALL)
    assert image[0, 3] == 0.5 and np.count_nonzero(image) == 1


def test_n3_and_n4_inputs_agree_and_intensity_is_ignored() -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform([-3, -3, 0, 0], [3, 3, 2, 1], (500, 4)).astype(np.float32)
    with_nan_intensity = pts.copy()
    with_nan_intensity[:, 3] = np.nan
    a = mnth_image(pts, SMALL)
    assert np.array_equal(a, mnth_image(pts[:, :3], SMALL))
    assert np.array_equal(a, mnth_image(with_nan_intensity, SMALL))
    assert np.array_equal(a, mnth_image(pts.astype(np.float64), SMALL))


def test_empty_cloud_gives_an_empty_image() -> None:
    image = mnth_image(np.zeros((0, 4), np.float32), SMALL)
    assert image.shape == (8, 8) and not image.any()


# ----------------------------------------------------------------------------- invariants


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(st.floats(-60, 60), st.floats(-60, 60), st.floats(-3, 4)),
        min_size=1,
        max_size=200,
    )
)
def test_values_lie_in_unit_interval(pts: list[tuple[float, float, float]]) -> None:
    image = mnth_image(np.array(pts), preset("cpu", height_offset_m=1.73))
    assert image.dtype == np.float32 and image.shape == (128, 128)
    assert image.min() >= 0.0 and image.max() <= 1.0


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(10, 117), st.integers(10, 117), st.floats(0.5, 1.5)),
        min_size=1,
        max_size=50,
    ),
    st.integers(-8, 8),
    st.integers(-8, 8),
)
def test_translating_by_whole_pixels_shifts_the_image(
    cells: list[tuple[int, int, float]], di: int, dj: int
) -> None:
    # Points at pixel centres (half a pixel from any edge) of the cpu grid; moving the cloud by
    # (-di, -dj) pixels along (x, y) moves pixel (i, j) to (i + di, j + dj) (row = size/2 - x/res).
    config = preset("cpu")
    res = config.resolution_m
    centres = cell_centers(config.size, res)
    ij = np.array([c[:2] for c in cells])
    z = np.array([c[2] for c in cells])
    pts = np.column_stack([centres[ij[:, 0], ij[:, 1]], z])
    moved = pts - [di * res, dj * res, 0.0]
    expected = np.roll(mnth_image(pts, config), (di, dj), axis=(0, 1))
    assert np.array_equal(mnth_image(moved, config), expected)


def test_image_pixels_are_the_cell_indices_of_the_kept_points() -> None:
    rng = np.random.default_rng(7)
    pts = rng.uniform([-50, -50, -1], [50, 50, 1], (5000, 3)).astype(np.float32)
    config = preset("cpu", height_offset_m=1.0)
    image = mnth_image(pts, config)
    h = pts[:, 2] + f32(1.0)
    kept = pts[(h >= f32(0.5)) & (h <= f32(1.5))]
    rows, cols, inside = cell_indices(kept, config.size, config.resolution_m)
    mask = np.zeros_like(image, dtype=bool)
    mask[rows[inside], cols[inside]] = True
    strict = kept[inside][:, 2] + f32(1.0) > f32(0.5)  # v > 0 shows; v = 0 (h = z_min) does not
    shown = np.zeros_like(mask)
    shown[rows[inside][strict], cols[inside][strict]] = True
    assert np.array_equal(image > 0, shown)
    assert not (image[~mask]).any()


# ----------------------------------------------------------------------------- cell helpers


def test_cell_indices_known_values_and_clamping() -> None:
    # size 8, res 0.5: (0.25, 0.25) -> u = w = 3.5 -> (3, 3); x = 9 -> u = -14 -> clamped -1.
    rows, cols, inside = cell_indices(np.array([[0.25, 0.25], [9.0, -9.0], [2.0, 2.0]]), 8, 0.5)
    assert rows.tolist() == [3, -1, 0] and cols.tolist() == [3, 8, 0]
    assert inside.tolist() == [True, False, True]
    assert rows.dtype == np.int64


def test_cell_centers_round_trip() -> None:
    for size, res in [(8, 0.5), (128, 0.6), (255, 0.05)]:
        centres = cell_centers(size, res)
        assert centres.shape == (size, size, 2)
        rows, cols, inside = cell_indices(centres.reshape(-1, 2), size, res)
        ii, jj = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
        assert inside.all()
        assert np.array_equal(rows, ii.ravel()) and np.array_equal(cols, jj.ravel())
    # centre of pixel (0, 0) of an 8 px / 0.5 m grid: x = y = 0.5 * (4 - 0.5) = 1.75 m.
    assert cell_centers(8, 0.5)[0, 0].tolist() == [1.75, 1.75]


def test_cell_indices_errors() -> None:
    with pytest.raises(ValueError, match=r"xy: expected an \[N, 2\] array"):
        cell_indices(np.zeros(4), 8, 0.5)
    with pytest.raises(ValueError, match="xy: NaN or infinite"):
        cell_indices(np.array([[np.nan, 0.0]]), 8, 0.5)


# ----------------------------------------------------------------------------- config


def test_presets_follow_the_papers() -> None:
    assert (PRESETS["wide"].size, PRESETS["wide"].resolution_m) == (256, 0.3)
    assert (PRESETS["fine"].size, PRESETS["fine"].resolution_m) == (256, 0.05)
    assert (PRESETS["cpu"].size, PRESETS["cpu"].resolution_m) == (128, 0.6)
    assert PRESETS["cpu"].extent_m == pytest.approx(PRESETS["wide"].extent_m) == pytest.approx(76.8)
    assert PRESETS["fine"].extent_m == pytest.approx(12.8)
    assert BEVConfig() == PRESETS["cpu"]
    assert (BEVConfig().z_min_m, BEVConfig().z_max_m) == (0.5, 1.5)


def test_preset_overrides_and_round_trip() -> None:
    config = preset("wide", height_offset_m=1.73)
    assert config.size == 256 and config.height_offset_m == 1.73
    assert from_dict(BEVConfig, to_dict(config)) == config
    with pytest.raises(ConfigError, match=r"unknown BEV preset 'huge'; presets: \['cpu'"):
        preset("huge")
    with pytest.raises(ConfigError, match="unknown option"):
        preset("cpu", pixels=3)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"size": 0}, "size must be in"),
        ({"size": 2.5}, "size must be an integer"),
        ({"resolution_m": -0.1}, "resolution_m must be a positive number"),
        ({"z_min_m": 1.5, "z_max_m": 0.5}, "needs z_min_m < z_max_m"),
        ({"height_offset_m": float("nan")}, "height_offset_m must be a finite number"),
    ],
)
def test_config_errors(fields: dict[str, float], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        BEVConfig(**fields)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- errors


@pytest.mark.parametrize("shape", [(10,), (10, 2), (10, 5), (2, 3, 4)])
def test_wrong_shapes_raise(shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match=r"points: expected an \[N, 3\] or \[N, 4\] point array"):
        mnth_image(np.zeros(shape, np.float32))


def test_non_numeric_input_raises() -> None:
    with pytest.raises(ValueError, match="points: expected real numbers"):
        mnth_image(np.array([["a", "b", "c"]]))


def test_nan_height_raises_naming_the_row() -> None:
    pts = np.zeros((5, 4), np.float32)
    pts[3, 2] = np.nan
    with pytest.raises(ValueError, match=r"1 of 5 points have NaN or infinite .*row 3"):
        mnth_image(pts, SMALL)


def test_nan_x_of_a_kept_point_raises() -> None:
    pts = np.array([[0.0, 0.0, 1.0], [np.nan, 0.0, 1.0]], np.float32)
    with pytest.raises(ValueError, match=r"NaN or infinite coordinates \(first at row 1"):
        mnth_image(pts, SMALL)


def test_height_offset_equal_to_z_min_is_fast_and_exact() -> None:
    """Regression: with height_offset_m == z_min_m the float32 threshold sits at 0, where
    an ulp-by-ulp walk never ended (preprocessing the simulated world hung)."""
    config = BEVConfig(size=8, resolution_m=1.0, height_offset_m=0.5)
    # Heights z + 0.5: -1e-9 -> just below 0.5 (dropped? no: 0.5 - 1e-9 rounds to 0.5 in
    # float32, so it is kept at value 0); 0.25 -> 0.75 kept at 0.25; -0.1 -> 0.4 dropped.
    pts = np.array([[0.5, 0.5, -1e-9], [1.5, 0.5, 0.25], [2.5, 0.5, -0.1]], np.float32)
    img = mnth_image(pts, config)
    assert img[3, 3] == 0.0 and img[2, 3] == np.float32(0.25) and img[1, 3] == 0.0
    assert np.count_nonzero(img) == 1


@settings(max_examples=150, deadline=None)
@given(
    st.one_of(st.floats(-50, 50), st.sampled_from([0.0, 0.5, 1.5, -1.73, 1e-30, 1e4])),
    st.one_of(st.floats(-50, 50), st.sampled_from([0.0, 0.5, 1.5, 1.73, -1e-30, -1e4])),
    st.booleans(),
)
def test_float32_window_threshold_is_the_exact_end_of_the_window(
    bound: float, offset: float, lower: bool
) -> None:
    # The threshold t satisfies the height test and its next float32 outwards does not, so
    # "z >= t" (lower) / "z <= t" (upper) is exactly "z + f32(offset) >= / <= f32(bound)".
    b, c = f32(bound), f32(offset)
    t = _float32_threshold(bound, offset, lower)
    out = np.nextafter(t, f32(-np.inf) if lower else f32(np.inf))
    if lower:
        assert t + c >= b and not out + c >= b
    else:
        assert t + c <= b and not out + c <= b
