"""Scan Context: bit-exact against a per-point loop, every convention, distance vs C++-style loops."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from toolkit.core.config import from_dict
from toolkit.core.errors import ConfigError
from toolkit.image.scancontext import (
    _EDGE_MARGIN_PER_SECTOR,
    ScanContextConfig,
    _all_shift_distances,
    distance,
    distance_batch,
    ring_key,
    scan_context,
    sector_key,
    shift_to_yaw,
)

f32 = np.float32
KITTI09 = "kitti09_seq09_f3_f10-14/velodyne"
BALM = "balm_realworld_subset/scans"
DEFAULT = ScanContextConfig()  # 20 rings of 4 m, 60 sectors of 6 degrees, +2 m


def reference_sc(points: np.ndarray, config: ScanContextConfig) -> np.ndarray:
    """The module docstring's definition, one point at a time (float32 range, libm angle)."""
    rings, sectors = config.rings, config.sectors
    k_r, max_r = f32(rings / config.max_range_m), f32(config.max_range_m)
    offset = f32(config.height_offset_m)
    top: dict[tuple[int, int], np.float32] = {}
    count: dict[tuple[int, int], int] = {}
    for x, y, z in np.asarray(points, dtype=np.float32)[:, :3]:
        r = np.sqrt(x * x + y * y)
        if r > max_r:
            continue
        t_r = r * k_r
        theta = math.atan2(float(y), float(x))
        if theta < 0:
            theta += 2 * math.pi
        t_s = theta / (2 * math.pi) * sectors
        if config.bin_index == "ceil":  # C++ makeScancontext
            i = max(min(rings, math.ceil(t_r)), 1) - 1
            j = max(min(sectors, math.ceil(t_s)), 1) - 1
        else:  # PyICP-SLAM pt2rs (divmod), with our drop beyond max range
            i, j = min(math.floor(t_r), rings - 1), min(math.floor(t_s), sectors - 1)
        h = z + offset
        top[i, j] = max(top.get((i, j), f32(-np.inf)), h)
        count[i, j] = count.get((i, j), 0) + 1
    desc = np.zeros((rings, sectors), dtype=np.float32)
    for key, value in top.items():
        if count[key] >= config.min_points_per_bin:
            desc[key] = value
    return desc


def reference_distance(
    a: np.ndarray, b: np.ndarray, config: ScanContextConfig
) -> tuple[float, int]:
    """C++ distanceBtnScanContext / distDirectSC / fastAlignUsingVkey, loop for loop."""
    a, b = a.astype(np.float64), b.astype(np.float64)
    sectors = a.shape[1]

    def direct(sc1: np.ndarray, sc2: np.ndarray) -> float:
        total, used = 0.0, 0
        for c in range(sectors):
            n1, n2 = float(np.linalg.norm(sc1[:, c])), float(np.linalg.norm(sc2[:, c]))
            if n1 == 0 or n2 == 0:
                continue
            total += float(sc1[:, c] @ sc2[:, c]) / (n1 * n2)
            used += 1
        return 1.0 - total / used if used else 1.0

    if config.search == "all":
        shifts = list(range(sectors))
    else:
        va, vb = a.mean(axis=0), b.mean(axis=0)
        best, best_norm = 0, math.inf
        for s in range(sectors):
            norm = float(np.linalg.norm(va - np.roll(vb, s)))
            if norm < best_norm:
                best, best_norm = s, norm
        radius = config.search_radius
        shifts = sorted({(best + d) % sectors for d in range(-radius, radius + 1)})
    best_shift, best_dist = 0, math.inf
    for s in shifts:
        d = direct(a, np.roll(b, s, axis=1))
        if d < best_dist:
            best_shift, best_dist = s, d
    return best_dist, best_shift


def kitti_scan(shared_path: Callable[[str], Path], frame: int) -> np.ndarray:
    return np.fromfile(shared_path(KITTI09) / f"{frame:06d}.bin", dtype="<f4").reshape(-1, 4)


def polar(r: float, deg: float, z: float) -> list[float]:
    return [r * math.cos(math.radians(deg)), r * math.sin(math.radians(deg)), z]


# ----------------------------------------------------------------------------- reference

CONVENTIONS = [
    {},
    {"bin_index": "floor"},
    {"min_points_per_bin": 5},
    {"height_offset_m": 0.0, "rings": 7, "sectors": 37, "max_range_m": 30.0},
]


@pytest.mark.parametrize("fields", CONVENTIONS, ids=["cpp", "floor", "min5", "odd"])
def test_matches_per_point_reference_on_kitti(
    shared_path: Callable[[str], Path], fields: dict[str, object]
) -> None:
    config = from_dict(ScanContextConfig, fields)
    points = kitti_scan(shared_path, 10)
    full = scan_context(points, config)
    assert full.shape == (config.rings, config.sectors) and full.dtype == np.float32
    assert np.count_nonzero(full) > 100
    sub = points[::6]  # ~21k points keeps the Python loop well under a second
    assert np.array_equal(scan_context(sub, config), reference_sc(sub, config))


def test_matches_per_point_reference_on_second_kitti_scan(
    shared_path: Callable[[str], Path],
) -> None:
    sub = kitti_scan(shared_path, 3)[1::6]
    assert np.array_equal(scan_context(sub), reference_sc(sub, DEFAULT))


def test_matches_per_point_reference_on_balm_pcd(shared_path: Callable[[str], Path]) -> None:
    o3d = pytest.importorskip("open3d")
    cloud = o3d.t.io.read_point_cloud(str(shared_path(BALM) / "full113.pcd"))
    xyz = cloud.point.positions.numpy()[::3]  # [N, 3] input, ~24k points, heights below -2 m
    config = ScanContextConfig(max_range_m=40.0)
    desc = scan_context(xyz, config)
    assert (desc < 0).any()  # points more than 2 m below the sensor keep negative maxima
    assert np.array_equal(desc, reference_sc(xyz, config))


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, 84), st.integers(0, 240), st.floats(-4, 4), st.floats(-1, 1)),
        min_size=1,
        max_size=60,
    ),
    st.sampled_from(["ceil", "floor"]),
)
def test_matches_reference_on_ring_and_sector_edges(
    cells: list[tuple[int, int, float, float]], bin_index: str
) -> None:
    # Radii on multiples of 1 m (every 4th on a ring edge, 80 m the last one, 81+ dropped),
    # angles on multiples of 1.5 degrees (every 4th a sector edge), some nudged by ~1e-6 rad.
    config = ScanContextConfig(bin_index=bin_index)  # type: ignore[arg-type]
    pts = np.array(
        [polar(r, a * 1.5 + nudge * 1e-4, z) for r, a, z, nudge in cells], dtype=np.float32
    )
    assert np.array_equal(scan_context(pts, config), reference_sc(pts, config))


@pytest.mark.parametrize("sectors", [60, 8])
def test_matches_reference_on_a_grid_with_many_points_on_edges(sectors: int) -> None:
    # An integer grid puts whole lines of points on the 0/90/180/270 (and, for 8 sectors, the
    # 45-degree) edges: the near-edge fallback handles thousands of points, not a few dozen.
    grid = np.mgrid[-40:41, -40:41].reshape(2, -1).T
    pts = np.column_stack([grid, (grid[:, 0] % 7) * 0.5]).astype(np.float32)
    config = ScanContextConfig(sectors=sectors, max_range_m=50.0)
    assert np.array_equal(scan_context(pts, config), reference_sc(pts, config))


def test_float32_angle_error_is_far_inside_the_edge_margin(
    shared_path: Callable[[str], Path],
) -> None:
    # The vectorised code trusts float32 arctan2 away from sector edges; check its error bound.
    xy = kitti_scan(shared_path, 11)[::4, :2]
    t32 = np.arctan2(-xy[:, 1], -xy[:, 0]) * f32(60 / (2 * math.pi)) + f32(30)
    exact = np.array([math.atan2(float(y), float(x)) for x, y in xy]) % (2 * math.pi)
    err = np.abs(t32 - exact / (2 * math.pi) * 60)
    err = np.minimum(err, 60 - err)  # 0 and 360 degrees are the same edge
    assert err.max() < _EDGE_MARGIN_PER_SECTOR * 60 / 8


# ----------------------------------------------------------------------------- known values


def test_known_bins_and_values() -> None:
    # Default: ring r / 4 m, sector deg / 6, value z + 2.
    pts = np.array(
        [
            [2.0, 0.0, 0.5],  # r 2 -> t_r 0.5 -> ring 0; theta 0 -> sector 0 (ceil clamps 0 to 1)
            polar(10.0, 33.0, 1.0),  # t_r 2.5 -> ring 2; t_s 5.5 -> sector 5
            polar(10.0, 34.0, 1.5),  # same bin, higher: 3.5 wins
            polar(79.0, 200.0, -3.0),  # ring 19, sector 33 (t_s 33.3); negative max kept
            [0.0, 0.0, 0.0],  # the origin: ring 0, sector 0 (ceil(0) clamped)
        ],
        dtype=np.float32,
    )
    desc = scan_context(pts)
    expected = np.zeros((20, 60), np.float32)
    expected[0, 0], expected[2, 5], expected[19, 33] = 2.5, 3.5, -1.0
    assert np.array_equal(desc, expected)


def test_edges_ceil_and_floor() -> None:
    # (0, 4): r = 4 -> t_r = 4 * 0.25 = 1 exactly; theta = pi/2 -> t_s = (pi/2)/(2 pi)*60 = 15
    # exactly (pi/2 and 2 pi are pi rounded times powers of two). ceil: (0, 14); floor: (1, 15).
    pts = np.array([[0.0, 4.0, 1.0]], dtype=np.float32)
    assert scan_context(pts)[0, 14] == 3.0
    assert scan_context(pts, ScanContextConfig(bin_index="floor"))[1, 15] == 3.0


def test_angle_zero_and_just_below_360() -> None:
    # y = -0.0: atan2 = -0.0, not negative, so theta 0 -> sector 0 in both modes.
    # y = -1e-6 at x = 10: theta = 2 pi - 1e-7 -> t_s just below 60 -> sector 59 in both modes.
    # r = 10 -> t_r 2.5 -> ring 2 in both modes.
    pts = np.array([[10.0, -0.0, 1.0], [10.0, -1e-6, 2.0]], dtype=np.float32)
    for bin_index in ("ceil", "floor"):
        desc = scan_context(pts, ScanContextConfig(bin_index=bin_index))  # type: ignore[arg-type]
        assert desc[2, 0] == 3.0 and desc[2, 59] == 4.0 and np.count_nonzero(desc) == 2


def test_max_range_is_inclusive_and_farther_points_are_dropped() -> None:
    # r = 80 exactly: t_r = 20 -> ring 19 (ceil and floor); r = 80.5 dropped (the C++ continue).
    pts = np.array([[80.0, 0.0, 1.0], [0.0, 80.5, 5.0], [-1e6, 0.0, 5.0]], dtype=np.float32)
    for bin_index in ("ceil", "floor"):
        desc = scan_context(pts, ScanContextConfig(bin_index=bin_index))  # type: ignore[arg-type]
        assert desc[19, 0] == 3.0 and np.count_nonzero(desc) == 1


def test_negative_heights_are_kept_and_empty_bins_are_zero() -> None:
    # C++: bins start at -1000, empty ones are reset to 0, so a negative maximum survives.
    pts = np.array([polar(5.0, 3.0, -4.5), polar(5.0, 3.5, -3.0)], dtype=np.float32)
    desc = scan_context(pts)
    assert desc[1, 0] == -1.0  # max(-4.5, -3.0) + 2
    assert np.count_nonzero(desc) == 1


def test_min_points_per_bin() -> None:
    pts = np.array([polar(5, 3, 1), polar(5, 4, 2), polar(15, 93, 1)], dtype=np.float32)
    desc = scan_context(pts, ScanContextConfig(min_points_per_bin=2))
    assert desc[1, 0] == 4.0 and desc[3, 15] == 0.0  # two points: kept; one point: empty


def test_n3_and_n4_inputs_agree() -> None:
    rng = np.random.default_rng(5)
    pts = rng.uniform([-90, -90, -3, 0], [90, 90, 3, 1], (3000, 4)).astype(np.float32)
    assert np.array_equal(scan_context(pts), scan_context(pts[:, :3]))
    assert np.array_equal(scan_context(pts), scan_context(pts.astype(np.float64)))


def test_empty_cloud() -> None:
    desc = scan_context(np.zeros((0, 3), np.float32))
    assert desc.shape == (20, 60) and not desc.any()


# ----------------------------------------------------------------------------- rotation


def bin_centre_cloud(bins: list[tuple[int, int, float]], k: int) -> np.ndarray:
    """Points at the centres of (ring, sector) bins, rotated by k sectors (never near an edge)."""
    return np.array(
        [polar((i + 0.5) * 4.0, (j + k + 0.5) * 6.0, z) for i, j, z in bins], dtype=np.float32
    )


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, 19), st.integers(0, 59), st.floats(0.0, 5.0)),
        min_size=3,
        max_size=40,
    ),
    st.integers(0, 59),
)
def test_yaw_by_k_sectors_rolls_k_columns_and_distance_recovers_it(
    bins: list[tuple[int, int, float]], k: int
) -> None:
    desc = scan_context(bin_centre_cloud(bins, 0))
    rotated = scan_context(bin_centre_cloud(bins, k))
    assert np.array_equal(rotated, np.roll(desc, k, axis=1))
    assert np.allclose(ring_key(rotated), ring_key(desc), rtol=0, atol=1e-12)
    # Cosine similarity ignores scale and skips empty columns, so some clouds match themselves
    # at a second shift (two lone bins in one ring); the property is about the others.
    table = _all_shift_distances(desc.astype(np.float64), rotated.astype(np.float64)[None])[0]
    assume(np.count_nonzero(table < 1e-9) == 1)
    key = sector_key(desc)
    assume(sum(np.array_equal(np.roll(key, s), key) for s in range(60)) == 1)
    for search in ("sector_key", "all"):
        dist, shift = distance(desc, rotated, ScanContextConfig(search=search))  # type: ignore[arg-type]
        assert shift == (-k) % 60
        assert abs(dist) < 1e-12


def test_distance_recovers_the_yaw_of_a_rotated_real_scan(
    shared_path: Callable[[str], Path],
) -> None:
    points = kitti_scan(shared_path, 12)
    desc = scan_context(points)
    for k in (7, 31):
        yaw = k * 2 * math.pi / 60
        rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        turned = points.copy()
        turned[:, :2] = points[:, :2].astype(np.float64) @ rot.T
        dist, shift = distance(desc, scan_context(turned))
        assert shift == 60 - k and dist < 0.01
        # cloud b = R(+yaw) cloud a, so R(shift_to_yaw) maps b back onto a: -yaw, wrapped
        assert shift_to_yaw(shift, 60) == pytest.approx(math.remainder(-yaw, 2 * math.pi))


# ----------------------------------------------------------------------------- distance


@pytest.mark.parametrize("search", ["sector_key", "all"])
def test_distance_matches_cpp_style_loops_on_real_scans(
    shared_path: Callable[[str], Path], search: str
) -> None:
    config = ScanContextConfig(search=search)  # type: ignore[arg-type]
    descs = [scan_context(kitti_scan(shared_path, f)) for f in (3, 10, 11, 14)]
    pairs = [(0, 1), (1, 2), (1, 3), (3, 0), (2, 2)]
    for i, j in pairs:
        dist, shift = distance(descs[i], descs[j], config)
        ref_dist, ref_shift = reference_distance(descs[i], descs[j], config)
        assert shift == ref_shift
        assert dist == pytest.approx(ref_dist, rel=1e-12, abs=1e-12)
    assert distance(descs[1], descs[1], config) == (0.0, 0)
    # consecutive frames (0.4 m apart) are closer than frames 0.7 s apart, which are closer
    # than frame 3 (2.8 m back)
    d11, d14, d3 = (distance(descs[1], descs[i], config)[0] for i in (2, 3, 0))
    assert d11 < d14 < d3


def test_distance_batch_equals_one_by_one() -> None:
    rng = np.random.default_rng(11)
    cands = rng.uniform(0, 5, (300, 20, 60)) * (rng.random((300, 20, 60)) < 0.3)
    query = cands[17]
    for search in ("sector_key", "all"):
        config = ScanContextConfig(search=search)  # type: ignore[arg-type]
        dists, shifts = distance_batch(query, cands, config)
        assert dists.shape == (300,) and shifts.dtype == np.int64
        one = [distance(query, c, config) for c in cands[:40]]
        assert np.allclose(dists[:40], [d for d, _ in one], rtol=0, atol=1e-12)
        assert shifts[:40].tolist() == [s for _, s in one]
        assert dists[17] == 0.0 and shifts[17] == 0
        for m in (0, 5, 299):
            ref = reference_distance(query, cands[m], config)
            assert shifts[m] == ref[1] and dists[m] == pytest.approx(ref[0], abs=1e-12)


def test_distance_known_values() -> None:
    # Two columns each. a = [[1, 0], [0, 1]] (column 0 = e0, column 1 = e1).
    a = np.array([[1.0, 0.0], [0.0, 1.0]])
    b = np.array([[0.0, 1.0], [1.0, 0.0]])  # a with its columns swapped
    all_shifts = ScanContextConfig(sectors=2, search="all")
    # shift 0: cos(e0, e1) = cos(e1, e0) = 0 -> dist 1; shift 1: both cos 1 -> dist 0.
    assert distance(a, b, all_shifts) == (0.0, 1)
    # An all-zero column is skipped: only column 1 counts, cos 1 -> 0.
    c = np.array([[0.0, 2.0], [0.0, 0.0]])
    d = np.array([[5.0, 3.0], [1.0, 0.0]])
    assert distance(c, d, ScanContextConfig(sectors=2, search="all")) == (0.0, 0)
    # No shared non-empty column at any shift -> 1.0 (the C++ code would divide 0 by 0).
    assert distance(np.zeros((2, 2)), a, all_shifts) == (1.0, 0)


def test_search_radius_follows_cpp_rounding() -> None:
    assert DEFAULT.search_radius == 3  # round(0.5 * 0.1 * 60)
    assert ScanContextConfig(sectors=50).search_radius == 3  # 2.5 rounds away from zero
    assert ScanContextConfig(sectors=30).search_radius == 2  # 1.5 -> 2
    assert ScanContextConfig(search_ratio=0.0).search_radius == 0


def test_sector_key_search_only_tries_shifts_near_the_key_alignment() -> None:
    # a: one column, (1, 5) at 0. b: (5, 0) at 20 and (0.5, 2.5) (parallel to a's) at 40.
    # Sector keys (column means: a 3 at 0; b 2.5 at 20, 1.5 at 40) align best at shift 40
    # (|diff|^2 = 0.5^2 + 1.5^2 = 2.5, against 1.5^2 + 2.5^2 = 8.5 at shift 20), and +-3
    # columns around 40 never reach 20. Shift 40: cos((1, 5), (5, 0)) = 1/sqrt(26) -> dist
    # 0.804; shift 20: cos = 1 -> dist 0, which only the full search finds.
    a = np.zeros((2, 60))
    a[:, 0] = [1.0, 5.0]
    b = np.zeros((2, 60))
    b[:, 20] = [5.0, 0.0]
    b[:, 40] = [0.5, 2.5]
    key = distance(a, b, ScanContextConfig(rings=2))
    full = distance(a, b, ScanContextConfig(rings=2, search="all"))
    assert key[1] == 40 and key[0] == pytest.approx(1 - 1 / math.sqrt(26))
    assert full == (pytest.approx(0.0, abs=1e-15), 20)
    assert reference_distance(a, b, ScanContextConfig(rings=2)) == pytest.approx(key)


# ----------------------------------------------------------------------------- keys, yaw


def test_ring_and_sector_keys() -> None:
    desc = np.zeros((2, 4), np.float32)
    desc[0] = [4.0, 0.0, -2.0, 0.0]
    desc[1] = [2.0, 2.0, 0.0, 0.0]
    assert ring_key(desc).tolist() == [0.5, 1.0]  # row means (C++)
    occupancy = ScanContextConfig(ring_key="occupancy")
    assert ring_key(desc, occupancy).tolist() == [0.5, 0.5]  # 2 of 4 bins non-empty in each
    assert sector_key(desc).tolist() == [3.0, 1.0, -1.0, 0.0]  # column means
    stack = np.stack([desc, 2 * desc])
    assert ring_key(stack).shape == (2, 2) and sector_key(stack).shape == (2, 4)


def test_shift_to_yaw() -> None:
    assert shift_to_yaw(0, 60) == 0.0
    assert shift_to_yaw(15, 60) == pytest.approx(math.pi / 2)
    assert shift_to_yaw(30, 60) == pytest.approx(math.pi)
    assert shift_to_yaw(45, 60) == pytest.approx(-math.pi / 2)
    assert shift_to_yaw(61, 60) == pytest.approx(2 * math.pi / 60)


# ----------------------------------------------------------------------------- errors


@pytest.mark.parametrize("shape", [(10,), (10, 2), (10, 6)])
def test_wrong_point_shapes_raise(shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match=r"points: expected an \[N, 3\] or \[N, 4\] point array"):
        scan_context(np.zeros(shape, np.float32))


def test_nan_coordinates_raise() -> None:
    pts = np.ones((4, 4), np.float32)
    pts[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"1 of 4 points have NaN or infinite .*row 2"):
        scan_context(pts)
    pts = np.ones((4, 4), np.float32)
    pts[1, 2] = np.nan  # a NaN height in a kept bin
    with pytest.raises(ValueError, match=r"NaN or infinite coordinates \(first at row 1"):
        scan_context(pts)


def test_descriptor_errors() -> None:
    good = np.zeros((20, 60))
    with pytest.raises(ValueError, match=r"desc_b: expected a \[rings, sectors\]"):
        distance(good, np.zeros(60))
    with pytest.raises(ValueError, match=r"candidates: shape \(2, 20, 59\) does not match"):
        distance_batch(good, np.zeros((2, 20, 59)))
    with pytest.raises(ValueError, match="desc_a: NaN or infinite"):
        distance(np.full((20, 60), np.nan), good)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"rings": 0}, "rings must be a positive integer"),
        ({"sectors": 1.5}, "sectors must be a positive integer"),
        ({"rings": 5000, "sectors": 5000}, "rings \\* sectors must be at most"),
        ({"max_range_m": 0.0}, "max_range_m must be a positive number"),
        ({"bin_index": "round"}, "bin_index must be ceil or floor, got 'round'"),
        ({"ring_key": "max"}, "ring_key must be mean or occupancy"),
        ({"search": "kdtree"}, "search must be sector_key or all"),
        ({"search_ratio": 2.0}, r"search_ratio must be in \[0, 1\]"),
        ({"min_points_per_bin": 0}, "min_points_per_bin must be a positive integer"),
    ],
)
def test_config_errors(fields: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        ScanContextConfig(**fields)  # type: ignore[arg-type]


def test_config_from_dict_checks_keys_and_choices() -> None:
    with pytest.raises(ConfigError, match=r"unknown option\(s\) \['lidar_height'\]"):
        from_dict(ScanContextConfig, {"lidar_height": 2.0})
    with pytest.raises(ConfigError, match=r"'bin_index' must be one of \['ceil', 'floor'\]"):
        from_dict(ScanContextConfig, {"bin_index": "round"})
