"""Every knob of the synthetic world and the simulated HDL-32E, in one table, plus size presets.

Seasons are NCLT's four sessions (Carlevaris-Bianco et al., IJRR 2016), the ones seeds 000/001
pair up: 2012-01-22 (winter, the map season), 2012-03-31 (spring), 2012-08-04 (summer),
2012-11-17 (autumn).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from toolkit.core.config import FieldError, from_dict, param
from toolkit.core.errors import ConfigError
from toolkit.datasets.nclt import SESSION_DATES

#: The simulated sessions, in time order (NCLT dates); the first is the map season.
SEASONS: tuple[str, ...] = SESSION_DATES
SEASON_LABELS: dict[str, str] = dict(zip(SESSION_DATES, ("WI", "SP", "SU", "AU")))
MAP_SEASON = SEASONS[0]
#: First scan of each session: 15:00 UTC (10:00 local) on its NCLT date. Fixed, so outputs
#: never depend on the wall clock.
SESSION_START_UTC = "15:00:00"


@dataclass(frozen=True)
class SimConfig:
    """The synthetic campus, its routes and the scanner (units in every help line)."""

    # Road network: an irregular grid whose outer ring of blocks is scenery only.
    grid_nodes: tuple[int, int] = param(
        (7, 7),
        "road intersections along x, y (>= 4 each: the route drives the inner ones, the outer "
        "ring bounds the campus; route_length_m must fit the inner grid)",
    )
    block_size_m: tuple[float, float] = param((64.0, 92.0), "min / max road spacing [m]")
    node_jitter_m: float = param(5.0, "std of the displacement of each intersection [m]")
    grid_rotation_deg: float = param(90.0, "road grid turned by U[0, this) [deg]")
    road_half_width_m: float = param(5.0, "half width of a road, kerb to centre line [m]")
    sidewalk_m: float = param(3.0, "sidewalk width between kerb and block [m]")
    # Route and traversals.
    route_length_m: float = param(1300.0, "length of the route every traversal drives [m]")
    scan_spacing_m: float = param(2.2, "distance between consecutive scans [m]")
    speed_mps: float = param(1.5, "mean Segway speed (NCLT's platform) [m/s]")
    map_traversals: int = param(5, "traversals of the map season")
    query_traversals: int = param(
        1, "traversals of every other season (2: an update half and an evaluation half)"
    )
    traversal_gap_s: float = param(900.0, "pause between traversals of one session [s]")
    lateral_offset_m: float = param(1.5, "traversals drive up to +- this off the centre line [m]")
    query_reverse: float = param(
        0.0, "share of each query season's traversals driven against the route's direction [0-1]"
    )
    query_route_share: tuple[float, float] = param(
        (1.0, 1.0),
        "min / max share of the route a query traversal covers, starting anywhere along it "
        "(partial, shifted routes) [0-1]",
    )
    query_footpath: float = param(
        0.0, "share of each query season's traversals walked on the footpath, not the road [0-1]"
    )
    footpath_offset_m: float = param(
        1.6, "footpath centre beyond the kerb (kerb-side fixtures stand within 1 m of it) [m]"
    )
    heading_jitter_deg: float = param(1.0, "std of the smooth heading wobble [deg]")
    pose_noise_m: float = param(0.05, "std of the written ground-truth position error [m]")
    pose_noise_deg: float = param(0.2, "std of the written ground-truth heading error [deg]")
    groundtruth_rate_hz: float = param(10.0, "rate of the written ground-truth rows [Hz]")
    body_height_m: float = param(
        0.5, "height of the NCLT body (z-up sensor) origin above the ground [m]"
    )
    terrain_relief_m: float = param(0.55, "std of the smooth ground relief (60-250 m waves) [m]")
    terrain_slope: float = param(0.01, "uniform tilt of the whole campus [m/m]")
    # Scanner (Velodyne HDL-32E manual: 32 lasers, -30.67 to +10.67 deg, a firing every
    # 46.08 us = 2170 firings a turn at 10 Hz, 80-100 m range, < 2 cm accuracy).
    beams: int = param(32, "laser beams, evenly spaced in elevation")
    elevation_deg: tuple[float, float] = param((-30.67, 10.67), "lowest / highest beam [deg]")
    beam_elevations_deg: tuple[float, ...] = param(
        (), "explicit beam elevations (another sensor; overrides beams / elevation_deg) [deg]"
    )
    azimuth_step_deg: float = param(0.166, "azimuth step between firings [deg]")
    max_range_m: float = param(80.0, "returns beyond this are dropped [m]")
    min_range_m: float = param(1.0, "returns closer than this (the robot itself) dropped [m]")
    range_noise_m: float = param(0.02, "std of the Gaussian range noise [m]")
    detection_range_m: float = param(
        100.0,
        "range at which a 10 %-reflective surface facing the beam is detected half the time [m]",
    )
    glass_return: float = param(0.1, "probability that a ray hitting glass returns [0-1]")
    dropout: float = param(0.02, "fraction of rays lost at random on top of detection [0-1]")
    # Content and change.
    change_rate: float = param(
        0.3, "fraction of movable objects (cars, furniture) that differ between consecutive seasons"
    )
    car_occupancy: float = param(0.6, "fraction of parking spots holding a car [0-1]")
    furniture_occupancy: float = param(0.6, "fraction of furniture spots holding an item [0-1]")
    bicycle_occupancy: float = param(0.5, "fraction of bike-rack spots holding a bicycle [0-1]")
    parking_block_prob: float = param(0.3, "probability that a block is a parking lot")
    park_block_prob: float = param(0.15, "probability that a block is a park")
    curb_parking_prob: float = param(0.6, "probability that a road side has kerb parking")
    street_tree_prob: float = param(0.75, "probability that a road side is lined with trees")
    lawn_shrub_prob: float = param(
        0.95, "probability that a tree-lined side has shrubs between trees"
    )
    bike_rack_prob: float = param(0.7, "probability that a road side has a bike rack")
    railing_prob: float = param(0.5, "probability that a road side has a railing stretch")
    furniture_per_side: float = param(4.0, "mean furniture spots (benches, bins) per road side [1]")
    trees_per_block: float = param(12.0, "mean trees per building block (parks: 3.5 x) [1]")
    bushes_per_block: float = param(24.0, "mean seasonal bushes (low foliage) per block [1]")
    construction_sites: int = param(1, "construction sites appearing after the map season")
    pedestrians_per_scan: float = param(4.0, "mean pedestrians within ~30 m of each scan")

    def __post_init__(self) -> None:
        def check(ok: bool, name: str, what: str) -> None:
            if not ok:  # FieldError: the CLI names the flag (--grid-nodes), the library the field
                raise FieldError("SimConfig", name, f"{what} (got {getattr(self, name)!r})")

        check(
            min(self.grid_nodes) >= 4,
            "grid_nodes",
            "needs at least 4 x 4 intersections (the route drives the inner ones)",
        )
        lo, hi = self.block_size_m
        inner = (self.grid_nodes[0] - 2) * (self.grid_nodes[1] - 2)
        longest = (inner - 1) * (hi + 4 * self.node_jitter_m)  # every inner node, longest blocks
        check(
            self.route_length_m <= longest,
            "route_length_m",
            f"must fit the {self.grid_nodes[0] - 2} x {self.grid_nodes[1] - 2} inner "
            f"intersections of grid_nodes {tuple(self.grid_nodes)} (at most ~{longest:.0f} m "
            "of self-avoiding route): raise grid_nodes or shorten the route",
        )
        check(0 < lo <= hi, "block_size_m", "must be 0 < min <= max")
        check(
            lo > 2 * (self.road_half_width_m + self.sidewalk_m) + 10,
            "block_size_m",
            "blocks must be wider than two roads and sidewalks plus 10 m",
        )
        check(self.route_length_m > 0, "route_length_m", "must be positive")
        check(self.scan_spacing_m > 0, "scan_spacing_m", "must be positive")
        check(self.speed_mps > 0, "speed_mps", "must be positive")
        check(1 <= self.map_traversals <= 32, "map_traversals", "must be in [1, 32]")
        check(1 <= self.query_traversals <= 32, "query_traversals", "must be in [1, 32]")
        check(self.traversal_gap_s > 300, "traversal_gap_s", "must exceed NCLT's 300 s split")
        check(self.groundtruth_rate_hz >= 2, "groundtruth_rate_hz", "must be at least 2 Hz")
        check(self.body_height_m >= 0, "body_height_m", "must be >= 0")
        check(self.beams >= 1, "beams", "must be at least 1")
        check(
            not self.beam_elevations_deg
            or (
                len(self.beam_elevations_deg) == self.beams
                and all(abs(e) < 90 for e in self.beam_elevations_deg)
            ),
            "beam_elevations_deg",
            "needs one elevation in (-90, 90) deg per beam (set beams to their count)",
        )
        check(self.elevation_deg[0] < self.elevation_deg[1], "elevation_deg", "must be low < high")
        check(0 < self.azimuth_step_deg <= 10, "azimuth_step_deg", "must be in (0, 10]")
        check(0 <= self.min_range_m < self.max_range_m, "max_range_m", "must exceed min_range_m")
        check(self.max_range_m <= 120, "max_range_m", "must stay inside the NCLT encoding (~120 m)")
        check(self.range_noise_m >= 0, "range_noise_m", "must be >= 0")
        check(self.detection_range_m > 0, "detection_range_m", "must be positive")
        check(self.terrain_relief_m >= 0, "terrain_relief_m", "must be >= 0")
        check(0 <= self.terrain_slope <= 0.1, "terrain_slope", "must be in [0, 0.1]")
        for name in (
            "dropout",
            "glass_return",
            "change_rate",
            "car_occupancy",
            "furniture_occupancy",
            "bicycle_occupancy",
            "parking_block_prob",
            "park_block_prob",
            "curb_parking_prob",
            "street_tree_prob",
            "lawn_shrub_prob",
            "bike_rack_prob",
            "railing_prob",
        ):
            check(0.0 <= getattr(self, name) <= 1.0, name, "must be in [0, 1]")
        check(self.dropout < 1.0, "dropout", "must be below 1")
        check(
            self.parking_block_prob + self.park_block_prob <= 1.0,
            "park_block_prob",
            "parking_block_prob + park_block_prob must be <= 1",
        )
        check(self.trees_per_block >= 0, "trees_per_block", "must be >= 0")
        check(self.bushes_per_block >= 0, "bushes_per_block", "must be >= 0")
        check(self.furniture_per_side >= 0, "furniture_per_side", "must be >= 0")
        check(
            self.route_length_m / self.scan_spacing_m < 65536,
            "scan_spacing_m",
            "gives more than 65535 scans per traversal (pedestrian ids would collide)",
        )
        check(self.construction_sites >= 0, "construction_sites", "must be >= 0")
        for name in ("query_reverse", "query_footpath"):
            check(0.0 <= getattr(self, name) <= 1.0, name, "must be in [0, 1]")
        lo_share, hi_share = self.query_route_share
        check(
            0.1 <= lo_share <= hi_share <= 1.0,
            "query_route_share",
            "must be 0.1 <= min <= max <= 1",
        )
        check(
            self.query_footpath == 0 or 1.4 <= self.footpath_offset_m,
            "footpath_offset_m",
            "must be >= 1.4 m: kerb-side poles and bins stand up to 1.0 m beyond the kerb",
        )
        check(
            self.query_footpath == 0
            or self.footpath_offset_m + 2.5 <= 0.6 * self.sidewalk_m + 1e-9,
            "sidewalk_m",
            "is too narrow for the footpath: the street trees stand 0.6 * sidewalk_m beyond the "
            "kerb, conifers reaching 2.4 m nearer; needs footpath_offset_m + 2.5 <= "
            "0.6 * sidewalk_m",
        )
        # Kerb parking: cars up to 2.05 m wide centred 1.2 m inside the kerb.
        check(
            self.lateral_offset_m + 0.3 <= self.road_half_width_m - 2.25,
            "lateral_offset_m",
            "drives into the kerb-side parked cars: needs lateral_offset_m <= "
            "road_half_width_m - 2.55",
        )
        check(self.pedestrians_per_scan >= 0, "pedestrians_per_scan", "must be >= 0")


#: The hard-world trajectories (issue 17, :mod:`toolkit.sim.variants`): half of each query
#: season's traversals reversed, half walked on the footpath (1.4 m beyond the kerb of a 6.5 m
#: sidewalk, 4 m or more from every map traversal), each covering 60-100% of the route from
#: anywhere along it; road traversals drive up to 2.4 m off the centre line (the map season's
#: five spread evenly over +-2.4 m, the held-out last one never at an edge, so a footpath
#: query has training scans within 5 m).
HARD_TRAJECTORIES: dict[str, Any] = {
    "query_reverse": 0.5,
    "query_footpath": 0.5,
    "query_route_share": (0.6, 1.0),
    "footpath_offset_m": 1.4,
    "sidewalk_m": 6.5,
    "lateral_offset_m": 2.4,
}
#: The trajectories before issue 17: every traversal drives the whole route forward on the
#: road, within 1.5 m of its centre line (the ``small`` world's, the SimConfig defaults).
PLAIN_TRAJECTORIES: dict[str, Any] = {
    "query_reverse": 0.0,
    "query_footpath": 0.0,
    "query_route_share": (1.0, 1.0),
    "footpath_offset_m": 1.6,
    "sidewalk_m": 3.0,
    "lateral_offset_m": 1.5,
}

#: Size presets. ``tiny``: tests (~105 scans a traversal, 3 map traversals, 5-7 places, 1 deg
#: azimuth: 11.5k rays instead of the real 69k); ``small``: the demo (~575 scans a map
#: traversal, 5 map traversals, every query season driven twice for map maintenance's update
#: and evaluation halves), ~40 cells of 40 m visited,
#: 30-39 places with >= 20 map-season scans over seeds 0-9); ``full``: benchmarks (~1680 scans a traversal, ~105 places, the scale of seed
#: 000's NCLT experiments). ``small-hard``: ``small`` with the query seasons on the hard-world
#: trajectories (:data:`HARD_TRAJECTORIES`). It is not the demo's default yet: measured on it
#: (issue 17), the demo's classifier localizes 4-9% of the live images (it is heading-bound) and
#: the descriptor 7-51% (not turn invariant), so every localizer-based stage downstream would
#: diagnose a localizer that fails nearly everywhere.
SIM_PRESETS: dict[str, dict[str, Any]] = {
    "tiny": {
        "grid_nodes": (5, 5),
        "route_length_m": 240.0,
        "map_traversals": 3,
        "azimuth_step_deg": 1.0,
        "pedestrians_per_scan": 2.0,
    },
    "small": {"query_traversals": 2},
    "small-hard": {"query_traversals": 2, **HARD_TRAJECTORIES},
    "full": {"grid_nodes": (12, 12), "route_length_m": 3800.0},
}


def sim_config(size: str = "small", **overrides: Any) -> SimConfig:
    """The preset ``size`` (``tiny``, ``small``, ``full``) with ``overrides`` applied."""
    if size not in SIM_PRESETS:
        raise ConfigError(f"unknown world size {size!r}; choose from {sorted(SIM_PRESETS)}")
    return from_dict(SimConfig, {**SIM_PRESETS[size], **overrides})


def season_name(season: str) -> str:
    """Normalise a season given as NCLT date or label (``"SU"``) to its date."""
    if season in SEASON_LABELS:
        return season
    for date, label in SEASON_LABELS.items():
        if season.upper() == label:
            return date
    raise ConfigError(
        f"unknown season {season!r}; seasons: {list(SEASONS)} or {list(SEASON_LABELS.values())}"
    )
