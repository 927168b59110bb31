"""Query-traversal variants: reversed, partial and shifted, on the footpath."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.core.errors import ConfigError
from toolkit.sim import SEASONS, World, sim_config
from toolkit.sim.config import MAP_SEASON, PLAIN_TRAJECTORIES
from toolkit.sim.variants import Variant, cut, draw_variants, has_variants, offset_polyline

HARD = {
    "query_reverse": 0.5,
    "query_footpath": 0.5,
    "query_route_share": (0.6, 0.9),
    "query_traversals": 2,
    "sidewalk_m": 7.0,
}


@pytest.fixture(scope="module")
def worlds() -> tuple[World, World]:
    """The tiny world of seed 3, plain and with every variant (no scan is cast)."""
    return World(sim_config("tiny", query_traversals=2), 3), World(sim_config("tiny", **HARD), 3)


def _yaw(poses: np.ndarray) -> np.ndarray:
    return np.arctan2(poses[:, 1, 0], poses[:, 0, 0])


class TestOffsetPolyline:
    def test_an_l_turn_moves_its_corner_along_the_bisector(self) -> None:
        # East 10 m then north 10 m; 2 m to the left: the first leg moves to y = 2, the second
        # to x = 8, so the mitred corner is (8, 2) (n_a + n_b = (-1, 1), 1 + d_a.d_b = 1).
        pts = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
        out = offset_polyline(pts, 2.0)
        np.testing.assert_allclose(out, [[0.0, 2.0], [8.0, 2.0], [8.0, 10.0]])

    def test_offsets_of_opposite_sign_cancel(self) -> None:
        pts = np.array([[0.0, 0.0], [5.0, 1.0], [6.0, 7.0], [-2.0, 9.0]])
        back = offset_polyline(offset_polyline(pts, 1.5), -1.5)
        np.testing.assert_allclose(back, pts, atol=1e-9)


class TestCut:
    def test_a_share_keeps_its_arc_and_reverses(self) -> None:
        u = np.arange(101.0)  # a 100 m line sampled every metre
        path = np.c_[u, np.zeros_like(u)]
        index = cut(path, u, 100.0, Variant(reverse=True, start=0.2, stop=0.5))
        assert u[index[0]] == 50.0 and u[index[-1]] == 20.0
        assert np.all(np.diff(u[index]) < 0)


class TestDrawVariants:
    def test_counts_are_the_shares_of_each_season(self) -> None:
        cfg = sim_config("tiny", **{**HARD, "query_traversals": 4})
        vs = draw_variants(cfg, 4, np.random.default_rng(0))
        assert sum(v.reverse for v in vs) == 2 and sum(v.footpath for v in vs) == 2
        for v in vs:
            assert 0.6 - 1e-9 <= v.stop - v.start <= 0.9 + 1e-9 and 0 <= v.start < v.stop <= 1

    def test_the_plain_world_has_none(self) -> None:
        assert not has_variants(sim_config("tiny"))
        assert not has_variants(sim_config("small", **PLAIN_TRAJECTORIES))
        assert has_variants(sim_config("small-hard"))
        assert sim_config("small") == sim_config("small", **PLAIN_TRAJECTORIES)  # the demo's
        assert Variant().plain and not Variant(start=0.1).plain


class TestWorld:
    def test_the_map_season_and_the_objects_stay_as_they_were_but_the_order(
        self, worlds: tuple[World, World]
    ) -> None:
        plain, _hard = worlds
        # Same campus (the sidewalk as before, so no footpath), reversed and partial queries.
        cfg = sim_config("tiny", **{**HARD, "query_footpath": 0.0, "sidewalk_m": 3.0})
        same_campus = World(cfg, 3)
        pairs = list(zip(plain.traversals[MAP_SEASON], same_campus.traversals[MAP_SEASON]))
        offsets = sorted(a.offset_m for a, _ in pairs)
        assert sorted(b.offset_m for _, b in pairs) == offsets  # at most two swapped
        for a, b in pairs:  # identical up to the first moved one (its draws end elsewhere)
            if a.offset_m != b.offset_m:
                break
            np.testing.assert_array_equal(a.poses, b.poses)
        assert all(b.variant is None for _, b in pairs)
        np.testing.assert_array_equal(plain.parts, same_campus.parts)
        assert plain.digest() != same_campus.digest()  # the query seasons differ

    def test_the_held_out_map_traversal_is_never_at_the_edge(self) -> None:
        # Footpath queries are 4 m from the outermost map traversal on their side; held out,
        # it would leave them no database scan within 5 m.
        for seed in range(6):
            world = World(sim_config("tiny", **{**HARD, "map_traversals": 5}), seed)
            offsets = [t.offset_m for t in world.traversals[MAP_SEASON]]
            assert sorted(offsets) == pytest.approx([-1.5, -0.75, 0.0, 0.75, 1.5])
            assert abs(offsets[-1]) < 1.5

    def test_reversed_traversals_face_the_other_way(self, worlds: tuple[World, World]) -> None:
        _plain, hard = worlds
        trips = [t for s in SEASONS[1:] for t in hard.traversals[s]]
        reversed_ = [t for t in trips if t.variant is not None and t.variant.reverse]
        assert len(reversed_) == 3  # one of the two traversals of each query season
        for t in reversed_:
            assert np.all(np.diff(t.route_arc) < 0)
            _, route_heading = hard.roads.at(t.route_arc)
            turn = np.angle(np.exp(1j * (_yaw(t.poses) - route_heading)))
            assert np.median(np.abs(turn)) > np.radians(170)

    def test_partial_traversals_cover_their_share(self, worlds: tuple[World, World]) -> None:
        _, hard = worlds
        length = hard.roads.length_m
        for s in SEASONS[1:]:
            for t in hard.traversals[s]:
                covered = (t.route_arc.max() - t.route_arc.min()) / length
                assert 0.5 < covered <= 0.9 + 1e-9
                assert t.route_arc.min() >= t.variant.start * length - 2.5

    def test_footpath_traversals_walk_beyond_the_kerb(self, worlds: tuple[World, World]) -> None:
        _, hard = worlds
        cfg = hard.config
        centre_of = {True: [], False: []}
        for s in SEASONS[1:]:
            for t in hard.traversals[s]:
                xy, _ = hard.roads.at(t.route_arc)
                lateral = np.linalg.norm(t.poses[:, :2, 3] - xy, axis=1)
                centre_of[t.variant.footpath].append(np.median(lateral))
        expected = cfg.road_half_width_m + cfg.footpath_offset_m
        assert len(centre_of[True]) == 3
        np.testing.assert_allclose(centre_of[True], expected, atol=0.3)
        assert max(centre_of[False]) <= cfg.lateral_offset_m + 0.3

    def test_headings_turn_smoothly(self, worlds: tuple[World, World]) -> None:
        # Regression: the footpath's wobble followed the route arc, which jumps at an inner
        # corner, and one scan's heading turned by 92 deg.
        _, hard = worlds
        for s in SEASONS[1:]:
            for t in hard.traversals[s]:
                step = np.abs(np.angle(np.exp(1j * np.diff(_yaw(t.poses)))))
                assert np.degrees(step.max()) < 40


class TestConfig:
    def test_a_narrow_sidewalk_has_no_footpath(self) -> None:
        with pytest.raises(ConfigError, match="sidewalk_m"):
            sim_config("tiny", query_footpath=0.5)

    def test_shares_are_checked(self) -> None:
        with pytest.raises(ConfigError, match="query_route_share"):
            sim_config("tiny", query_route_share=(0.9, 0.5))
        with pytest.raises(ConfigError, match="query_reverse"):
            sim_config("tiny", query_reverse=1.5)

    def test_road_traversals_stay_clear_of_parked_cars(self) -> None:
        with pytest.raises(ConfigError, match="parked cars"):
            sim_config("tiny", lateral_offset_m=3.0)
