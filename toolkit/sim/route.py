"""Road network, the route every traversal drives, and the traversals (stamps, true and noisy poses).

The roads form an irregular grid: spacings drawn per row / column, every intersection jittered,
the whole grid turned by a random angle so that roads cross the 40 m place cells obliquely.
The route is a self-avoiding walk over the inner intersections (the outer ring of blocks is
scenery, so every scan sees buildings on both sides), with rounded turns. A traversal drives
it at a lateral offset with a slow wobble and heading jitter, at ~1.5 m/s like NCLT's Segway.
"""

from __future__ import annotations

import calendar
import itertools
import time
from dataclasses import dataclass

import numpy as np

from toolkit.core.errors import ConfigError
from toolkit.sim.config import MAP_SEASON, SEASONS, SESSION_START_UTC, SimConfig
from toolkit.sim.terrain import Terrain
from toolkit.sim.variants import (
    Variant,
    cut,
    draw_variants,
    has_variants,
    offset_polyline,
    route_polyline,
)

#: Radius of the rounded turns at intersections [m] (the road is 10 m wide).
TURN_RADIUS_M = 6.0
#: Sampling step of the dense centre line [m].
STEP_M = 0.05
#: Correlation time of the written pose error [s] (GPS/RTK-SLAM errors drift slowly).
POSE_NOISE_TAU_S = 2.0


@dataclass(frozen=True)
class RoadNetwork:
    """Intersections ``nodes [NX, NY, 2]`` (world xy, m) and the route over them.

    ``route_nodes`` are grid indices of the route's intersections; ``centre`` is the route's
    dense centre line ``[M, 2]`` with its arc length ``arc [M]`` and heading ``heading [M]``
    (rad, unwrapped).
    """

    nodes: np.ndarray
    route_nodes: tuple[tuple[int, int], ...]
    centre: np.ndarray
    arc: np.ndarray
    heading: np.ndarray

    @property
    def length_m(self) -> float:
        return float(self.arc[-1])

    def edges(self) -> list[tuple[tuple[int, int], tuple[int, int]]]:
        """Every road segment as a pair of grid indices."""
        nx, ny = self.nodes.shape[:2]
        out = [((i, j), (i + 1, j)) for i in range(nx - 1) for j in range(ny)]
        return out + [((i, j), (i, j + 1)) for i in range(nx) for j in range(ny - 1)]

    def at(self, arc_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centre-line points ``[K, 2]`` and headings ``[K]`` at arc lengths ``arc_m [K]``."""
        s = np.clip(np.asarray(arc_m, dtype=np.float64), 0.0, self.length_m)
        xy = np.stack([np.interp(s, self.arc, self.centre[:, k]) for k in range(2)], axis=1)
        return xy, np.interp(s, self.arc, self.heading)


def _grid_nodes(cfg: SimConfig, rng: np.random.Generator) -> np.ndarray:
    nx, ny = cfg.grid_nodes
    lo, hi = cfg.block_size_m
    xs = np.concatenate([[0.0], np.cumsum(rng.uniform(lo, hi, nx - 1))])
    ys = np.concatenate([[0.0], np.cumsum(rng.uniform(lo, hi, ny - 1))])
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)
    jitter = np.clip(rng.normal(0.0, cfg.node_jitter_m, grid.shape), -2 * cfg.node_jitter_m, None)
    grid = grid + np.clip(jitter, None, 2 * cfg.node_jitter_m)
    angle = rng.uniform(0.0, np.radians(cfg.grid_rotation_deg))
    c, s = np.cos(angle), np.sin(angle)
    grid = grid @ np.array([[c, s], [-s, c]])
    # Positive coordinates with a 100 m margin: NCLT-like numbers, nothing near the origin.
    return grid - grid.reshape(-1, 2).min(axis=0) + 100.0


def _self_avoiding_walk(
    nodes: np.ndarray, target_m: float, rng: np.random.Generator, budget: int = 50000
) -> list[tuple[int, int]]:
    """DFS over inner intersections until the path is ``target_m`` long (self-avoiding).

    Neighbours are tried in Warnsdorff order (fewest free neighbours first, randomised), which
    keeps the walk from boxing itself in, with turns preferred over going straight.
    """
    nx, ny = nodes.shape[:2]
    inner = [(i, j) for i in range(1, nx - 1) for j in range(1, ny - 1)]
    start = inner[int(rng.integers(len(inner)))]

    def free(node: tuple[int, int], used: set[tuple[int, int]]) -> list[tuple[int, int]]:
        i, j = node
        return [
            (a, b)
            for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1))
            if 1 <= a < nx - 1 and 1 <= b < ny - 1 and (a, b) not in used
        ]

    best_len = 0.0
    stack = [[start]]
    for _ in range(budget):
        if not stack:
            break
        path = stack.pop()
        length = float(
            sum(np.linalg.norm(nodes[b] - nodes[a]) for a, b in itertools.pairwise(path))
        )
        best_len = max(best_len, length)
        if length >= target_m:
            return path
        used = set(path)
        nbrs = free(path[-1], used)
        straight = (
            (2 * path[-1][0] - path[-2][0], 2 * path[-1][1] - path[-2][1])
            if len(path) > 1
            else None
        )
        keys = [
            len(free(nb, used | {nb})) + rng.uniform(0.0, 1.5) + (0.7 if nb == straight else 0.0)
            for nb in nbrs
        ]
        for k in np.argsort(keys)[::-1]:  # best last, so it is popped first
            stack.append([*path, nbrs[int(k)]])
    raise ConfigError(
        f"SimConfig.route_length_m={target_m:g} does not fit the road grid (longest "
        f"self-avoiding route found: {best_len:.0f} m); raise grid_nodes or shorten the route"
    )


def _fillet(points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Dense centre line of a polyline with rounded corners: xy ``[M, 2]``, heading ``[M]``."""
    xy: list[np.ndarray] = []
    hd: list[np.ndarray] = []

    def line(a: np.ndarray, b: np.ndarray, include_end: bool) -> None:
        d = b - a
        n = max(int(np.ceil(np.linalg.norm(d) / STEP_M)), 1)
        t = np.arange(n + 1 if include_end else n) / n
        xy.append(a + t[:, None] * d)
        hd.append(np.full(len(t), np.arctan2(d[1], d[0])))

    cur = points[0]
    for k in range(1, len(points) - 1):
        d_in = points[k] - points[k - 1]
        d_out = points[k + 1] - points[k]
        len_in, len_out = np.linalg.norm(d_in), np.linalg.norm(d_out)
        d_in, d_out = d_in / len_in, d_out / len_out
        cross = d_in[0] * d_out[1] - d_in[1] * d_out[0]
        phi = float(np.arctan2(cross, np.dot(d_in, d_out)))
        if abs(phi) < 1e-6:
            continue
        tan_half = np.tan(abs(phi) / 2)
        t = min(radius * tan_half, 0.45 * len_in, 0.45 * len_out)
        r = t / tan_half
        a_pt, b_pt = points[k] - d_in * t, points[k] + d_out * t
        line(cur, a_pt, include_end=False)
        h0 = np.arctan2(d_in[1], d_in[0])
        centre = a_pt + np.sign(phi) * r * np.array([-d_in[1], d_in[0]])
        n = max(int(np.ceil(r * abs(phi) / STEP_M)), 1)
        h = h0 + phi * np.arange(n) / n
        xy.append(centre + np.sign(phi) * r * np.stack([np.sin(h), -np.cos(h)], axis=1))
        hd.append(h)
        cur = b_pt
    line(cur, points[-1], include_end=True)
    return np.concatenate(xy), np.unwrap(np.concatenate(hd))


def build_roads(cfg: SimConfig, rng: np.random.Generator) -> RoadNetwork:
    """The road grid and the route (see the module docstring); deterministic in ``rng``."""
    nodes = _grid_nodes(cfg, rng)
    walk = _self_avoiding_walk(nodes, cfg.route_length_m, rng)
    pts = np.array([nodes[n] for n in walk])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    # Cut the last segment so that the polyline is exactly route_length_m long.
    k = int(np.searchsorted(cum, cfg.route_length_m))
    end = pts[k - 1] + (pts[k] - pts[k - 1]) * (cfg.route_length_m - cum[k - 1]) / seg[k - 1]
    pts = np.vstack([pts[:k], end])
    centre, heading = _fillet(pts, TURN_RADIUS_M)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(centre, axis=0), axis=1))])
    return RoadNetwork(nodes, tuple(walk[: k + 1]), centre, arc, heading)


@dataclass(frozen=True)
class Traversal:
    """One drive along the route.

    Attributes:
        season: NCLT date of the session; ``index``: traversal number within it.
        stamps: int64 ``[S]`` scan times (µs since the epoch, on the session's date).
        poses: float64 ``[S, 4, 4]`` true ``T_world_sensor`` used for ray casting.
        route_arc: float64 ``[S]`` arc length of the route centre line at each scan [m].
        gt_stamps: int64 ``[G]`` ground-truth row times, ``groundtruth_rate_hz`` apart.
        gt_poses: float64 ``[G, 4, 4]`` written (noisy) ``T_world_sensor`` at those times.
        offset_m: the traversal's mean lateral offset from the centre line (left of the
            route's own direction positive, also when it is driven in reverse).
        variant: how a query traversal departs from the map season's drive (None: it
            does not; :mod:`toolkit.sim.variants`).
    """

    season: str
    index: int
    stamps: np.ndarray
    poses: np.ndarray
    route_arc: np.ndarray
    gt_stamps: np.ndarray
    gt_poses: np.ndarray
    offset_m: float
    variant: Variant | None = None


def session_start_us(date: str) -> int:
    """Microseconds since the epoch of ``SESSION_START_UTC`` on ``date`` (YYYY-MM-DD)."""
    return (
        calendar.timegm(time.strptime(f"{date} {SESSION_START_UTC}", "%Y-%m-%d %H:%M:%S")) * 10**6
    )


def _smooth_noise(
    rng: np.random.Generator, s: np.ndarray, sigma: float, scale: float
) -> np.ndarray:
    """Sum of three random sinusoids of wavelength ~``scale``, std ``sigma``."""
    out = np.zeros_like(s)
    for _ in range(3):
        lam = scale * rng.uniform(0.5, 1.5)
        out += np.sin(2 * np.pi * s / lam + rng.uniform(0, 2 * np.pi))
    return out * sigma * np.sqrt(2.0 / 3.0)


def _ar1(rng: np.random.Generator, n: int, dt: float, sigma: float) -> np.ndarray:
    """Stationary AR(1) sequence (std ``sigma``, correlation time ``POSE_NOISE_TAU_S``)."""
    from scipy.signal import lfilter

    a = np.exp(-dt / POSE_NOISE_TAU_S)
    eps = rng.normal(0.0, sigma * np.sqrt(1 - a * a), n)
    eps[0] = rng.normal(0.0, sigma)
    return lfilter([1.0], [1.0, -a], eps)


def rpy_stack(xyz: np.ndarray, rpy: np.ndarray) -> np.ndarray:
    """``[K, 4, 4]`` poses from ``xyz [K, 3]`` and roll, pitch, yaw ``[K, 3]`` (rad, Rz Ry Rx)."""
    cr, sr = np.cos(rpy[:, 0]), np.sin(rpy[:, 0])
    cp, sp = np.cos(rpy[:, 1]), np.sin(rpy[:, 1])
    cy, sy = np.cos(rpy[:, 2]), np.sin(rpy[:, 2])
    out = np.zeros((len(xyz), 4, 4))
    out[:, 0, 0], out[:, 0, 1], out[:, 0, 2] = (
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
    )
    out[:, 1, 0], out[:, 1, 1], out[:, 1, 2] = (
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
    )
    out[:, 2, 0], out[:, 2, 1], out[:, 2, 2] = -sp, cp * sr, cp * cr
    out[:, :3, 3] = xyz
    out[:, 3, 3] = 1.0
    return out


def on_terrain(
    terrain: Terrain, xy: np.ndarray, yaw: np.ndarray, height_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Sensor positions ``[K, 3]`` ``height_m`` above the ground at ``xy [K, 2]`` and the roll,
    pitch, yaw ``[K, 3]`` of a platform standing on it (heading ``yaw [K]``).

    ``T = Rz(yaw) Ry(pitch) Rx(roll)``: nose up (the ground rising ahead) is a negative pitch,
    the left side up a positive roll.
    """
    grad = terrain.gradient(xy)
    ahead = grad[:, 0] * np.cos(yaw) + grad[:, 1] * np.sin(yaw)
    left = -grad[:, 0] * np.sin(yaw) + grad[:, 1] * np.cos(yaw)
    xyz = np.c_[xy, terrain.height(xy) + height_m]
    return xyz, np.stack([np.arctan(left), -np.arctan(ahead), yaw], axis=1)


def _variant_line(
    roads: RoadNetwork, variant: Variant, offset_m: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A varied traversal's line ``[M, 2]`` (in driving order, with its wobble) and the route
    arc ``[M]`` of each sample: the road's offset centre line, or the footpath (the mitred
    offset polyline, rounded), cut to the variant's share of the route and maybe reversed."""
    if variant.footpath:
        corners = route_polyline(roads.nodes, roads.route_nodes, roads.centre[-1])
        line, heading = _fillet(offset_polyline(corners, offset_m), TURN_RADIUS_M)
        from scipy.spatial import cKDTree

        u = roads.arc[cKDTree(roads.centre).query(line)[1]]
        base = 0.0
    else:
        line, heading, u, base = roads.centre, roads.heading, roads.arc, offset_m
    normal = np.stack([-np.sin(heading), np.cos(heading)], axis=1)
    index = cut(line, u, roads.length_m, variant)
    # The wobble follows the line's own arc: the route arc of a footpath's inner corner jumps.
    own = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    wobble = _smooth_noise(rng, own[index], 0.15, 60.0)
    return line[index] + (base + wobble)[:, None] * normal[index], u[index]


def plan_traversal(
    cfg: SimConfig,
    roads: RoadNetwork,
    season: str,
    index: int,
    offset_m: float,
    start_us: int,
    rng: np.random.Generator,
    terrain: Terrain | None = None,
    variant: Variant | None = None,
) -> Traversal:
    """Stamps, true poses and noisy ground-truth rows of one traversal starting at ``start_us``
    (on ``terrain``: the platform's height, roll and pitch follow the ground; ``variant``: a
    reversed, partial or footpath traversal, :mod:`toolkit.sim.variants`)."""
    terrain = terrain or Terrain.flat()
    if variant is None or variant.plain:
        u = roads.arc
        wobble = _smooth_noise(rng, u, 0.15, 60.0)
        normal = np.stack([-np.sin(roads.heading), np.cos(roads.heading)], axis=1)
        path = roads.centre + (offset_m + wobble)[:, None] * normal
    else:
        path, u = _variant_line(roads, variant, offset_m, rng)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    d = np.gradient(path, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    heading += _smooth_noise(rng, s, np.radians(cfg.heading_jitter_deg), 25.0)
    speed = cfg.speed_mps * (1.0 + 0.1 * np.sin(2 * np.pi * s / 97.0 + rng.uniform(0, 2 * np.pi)))
    t = np.concatenate([[0.0], np.cumsum(np.diff(s) * 2.0 / (speed[1:] + speed[:-1]))])

    def pose_at(t_rel_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        sq = np.interp(t_rel_s, t, s)
        xy = np.stack([np.interp(sq, s, path[:, k]) for k in range(2)], axis=1)
        return xy, np.interp(sq, s, heading), np.interp(sq, s, u)

    scan_s = np.arange(1.0, s[-1] - 1.0, cfg.scan_spacing_m)
    rel_us = np.rint(np.interp(scan_s, s, t) * 1e6).astype(np.int64)
    xy, yaw, route_arc = pose_at(rel_us / 1e6)
    poses = rpy_stack(*on_terrain(terrain, xy, yaw, cfg.body_height_m))

    dt_us = round(1e6 / cfg.groundtruth_rate_hz)
    dt = dt_us / 1e6
    gt_rel_us = np.arange(0, int(t[-1] * 1e6) + 1, dt_us, dtype=np.int64)
    gxy, gyaw, _ = pose_at(gt_rel_us / 1e6)
    n = len(gt_rel_us)
    sig_m, sig_r = cfg.pose_noise_m, np.radians(cfg.pose_noise_deg)
    noise = [
        _ar1(rng, n, dt, sig) for sig in (sig_m, sig_m, sig_m / 2, sig_r / 4, sig_r / 4, sig_r)
    ]
    gxyz, grpy = on_terrain(terrain, gxy, gyaw, cfg.body_height_m)
    gt = rpy_stack(gxyz + np.stack(noise[:3], axis=1), grpy + np.stack(noise[3:], axis=1))
    return Traversal(
        season,
        index,
        start_us + rel_us,
        poses,
        route_arc,
        start_us + gt_rel_us,
        gt,
        offset_m,
        variant,
    )


def plan_sessions(
    cfg: SimConfig, roads: RoadNetwork, rng: np.random.Generator, terrain: Terrain | None = None
) -> dict[str, list[Traversal]]:
    """All traversals: ``map_traversals`` in the map season, ``query_traversals`` elsewhere.

    Map-season offsets are spread evenly over ``+-lateral_offset_m`` (shuffled), so the held-out
    last traversal is not at the edge of what training saw; query seasons draw theirs uniformly
    (footpath traversals: ``road_half_width_m + footpath_offset_m`` on a side drawn at random)
    and may be reversed or partial (:mod:`toolkit.sim.variants`). Traversals of one session
    are ``traversal_gap_s`` apart.
    """
    out: dict[str, list[Traversal]] = {}
    # Variants draw from a child generator (spawning draws nothing from ``rng``): a world
    # without them plans exactly as before, and one with them keeps the same map season.
    varied = rng.spawn(1)[0] if has_variants(cfg) else None
    for season in SEASONS:
        n = cfg.map_traversals if season == MAP_SEASON else cfg.query_traversals
        if season == MAP_SEASON and n > 1:
            offsets = rng.permutation(np.linspace(-cfg.lateral_offset_m, cfg.lateral_offset_m, n))
            if varied is not None and n > 2 and abs(offsets[-1]) == cfg.lateral_offset_m:
                # The held-out last traversal stays off the edges, so the training traversals
                # (the database) span the road and footpath queries keep map scans in 5 m.
                inner = int(np.flatnonzero(np.abs(offsets) < cfg.lateral_offset_m)[0])
                offsets[[inner, -1]] = offsets[[-1, inner]]
        else:
            offsets = rng.uniform(-cfg.lateral_offset_m, cfg.lateral_offset_m, n)
        variants: list[Variant | None] = [None] * n
        if varied is not None and season != MAP_SEASON:
            variants = list(draw_variants(cfg, n, varied))
            for k, v in enumerate(variants):
                if v is not None and v.footpath:  # the sidewalk of a side drawn at random
                    side = 1.0 if varied.random() < 0.5 else -1.0
                    offsets[k] = side * (cfg.road_half_width_m + cfg.footpath_offset_m)
        start = session_start_us(season)
        trips: list[Traversal] = []
        for k in range(n):
            offset = float(offsets[k])
            trip = plan_traversal(cfg, roads, season, k, offset, start, rng, terrain, variants[k])
            trips.append(trip)
            start = int(trip.gt_stamps[-1]) + int(cfg.traversal_gap_s * 1e6)
        out[season] = trips
    return out
