"""The synthetic world: roads, campus objects per season, traversals, and ray casting into it.

A :class:`World` is a pure function of ``(SimConfig, seed)``: every random draw comes from
``numpy.random.default_rng([seed, stream, ...])`` with a fixed stream per purpose, so
:func:`toolkit.sim.load_world` rebuilds exactly the world that was written, and a scan's
randomness (dropout, noise, pedestrians) depends only on which scan it is, never on the order
or the process in which scans are simulated.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from toolkit.core.errors import ConfigError
from toolkit.sim.campus import Campus, build_campus
from toolkit.sim.config import SEASONS, SimConfig, season_name
from toolkit.sim.lidar import (
    Hdl32e,
    Pedestrians,
    SceneTables,
    Trace,
    detection_probability,
    rotate,
    single_thread_blas,
    trace,
)
from toolkit.sim.objects import (
    DENSITY,
    DYNAMIC_ID_MIN,
    KIND_NAMES,
    KINDS,
    PENETRATION_M,
    ROAD_REFLECTIVITY,
    part_columns,
    parts_mesh,
)
from toolkit.sim.route import RoadNetwork, Traversal, build_roads, plan_sessions
from toolkit.sim.seasons import add_bicycles, add_cars, add_furniture
from toolkit.sim.terrain import Terrain, build_terrain, drape, ground_mesh

if TYPE_CHECKING:
    from toolkit.sim.truth import WorldTruth

#: Random streams (second seed word) per purpose.
_ROADS, _CAMPUS, _MOVABLE, _PLAN, _SCAN, _TERRAIN = range(6)
#: Ground mesh reaches this far past the outermost intersections [m] (beyond max range).
GROUND_MARGIN_M = 150.0
#: Resolution of the road raster that gives ground hits on asphalt their reflectivity [m].
ROAD_RASTER_M = 0.5
#: Pedestrians per scan are capped (ids: 16 per scan in the dynamic range).
MAX_PEDESTRIANS = 16


@dataclass(frozen=True)
class ScanReturns:
    """One simulated scan as the sensor reports it: ``xyz_velodyne`` float32 ``[N, 3]`` (NCLT
    Velodyne frame, z down), ``intensity`` uint8, object ``labels`` int64, ``laser`` uint8
    (beam, 0 = lowest) and ``ray`` int64 (index into the scan pattern), all ``[N]``, in firing
    order; ``T_sensor_velodyne [4, 4]`` (NCLT calibration) gives the z-up sensor frame."""

    xyz_velodyne: np.ndarray
    intensity: np.ndarray
    labels: np.ndarray
    laser: np.ndarray
    ray: np.ndarray
    T_sensor_velodyne: np.ndarray

    @property
    def xyz(self) -> np.ndarray:
        """float32 ``[N, 3]``: the returns in the z-up sensor (NCLT body) frame."""
        T = self.T_sensor_velodyne
        return rotate(self.xyz_velodyne, T[:3, :3]) + T[:3, 3].astype(np.float32)

    def height(self, offset_m: float) -> np.ndarray:
        """float32 ``[N]``: sensor-frame z plus ``offset_m`` (height above the ground at the
        robot), from one row of the calibration (cheaper than :attr:`xyz`)."""
        T = self.T_sensor_velodyne
        return self.xyz_velodyne @ T[2, :3].astype(np.float32) + np.float32(T[2, 3] + offset_m)

    def points(self) -> np.ndarray:
        """float32 ``[N, 4]``: sensor-frame x, y, z and intensity."""
        return np.concatenate([self.xyz, self.intensity[:, None].astype(np.float32)], axis=1)


class World:
    """Roads, objects, traversals and the simulated scanner of one ``(config, seed)``.

    Attributes:
        config, seed: what the world was built from.
        roads: the road grid and the route (:class:`toolkit.sim.route.RoadNetwork`).
        campus: objects (ids, kinds, season masks, parts), slots, construction sites.
        traversals: season date -> list of :class:`toolkit.sim.route.Traversal`.
        lidar: the HDL-32E scan pattern.
    """

    def __init__(self, config: SimConfig, seed: int) -> None:
        self.config = config
        self.seed = int(seed)
        self.roads: RoadNetwork = build_roads(config, self._rng(_ROADS))
        self.campus: Campus = build_campus(config, self.roads, self._rng(_CAMPUS))
        movable = self._rng(_MOVABLE)
        objs = self.campus.objects
        slots = self.campus.slots
        rate = config.change_rate
        add_cars(objs, slots.cars, config.car_occupancy, rate, movable)
        add_furniture(objs, slots.furniture, config.furniture_occupancy, rate, movable)
        add_bicycles(objs, slots.bicycles, config.bicycle_occupancy, rate, movable)
        centre = self.bounds().mean(axis=0)
        self.terrain: Terrain = build_terrain(
            config.terrain_relief_m, config.terrain_slope, centre, self._rng(_TERRAIN)
        )
        self.parts = drape(objs.table(), self.terrain)
        self.kinds = np.asarray(objs.kinds, dtype=np.int64)
        self.masks = np.asarray(objs.masks, dtype=np.int64)
        self.traversals: dict[str, list[Traversal]] = plan_sessions(
            config, self.roads, self._rng(_PLAN), self.terrain
        )
        self.lidar = Hdl32e(config)
        self._reflectivity = self._object_reflectivity()
        self._road: tuple[np.ndarray, np.ndarray] | None = None
        self._scenes: dict[str, SceneTables] = {}
        glass = np.array([KINDS[k].surface == "glass" for k in KIND_NAMES])[self.kinds]
        self._glass = np.append(glass, False)  # the extra entry: pedestrians
        #: open3d ray-casting threads (0 = all cores; worker processes use 1 each).
        self.threads = 0

    def _rng(self, stream: int, *words: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, stream, *words])

    # ------------------------------------------------------------------ description
    @property
    def n_objects(self) -> int:
        """Object ids are ``0 .. n_objects - 1`` (0 = ground); dynamic ids come on top."""
        return len(self.kinds)

    def kind_of(self, object_id: int) -> str:
        return KIND_NAMES[int(self.kinds[object_id])]

    def present(self, season: str) -> np.ndarray:
        """bool ``[n_objects]``: which objects exist in ``season`` (date or label)."""
        bit = SEASONS.index(season_name(season))
        return (self.masks >> bit & 1).astype(bool)

    def bounds(self) -> np.ndarray:
        """``[[xmin, ymin], [xmax, ymax]]`` of the road grid (world metres)."""
        flat = self.roads.nodes.reshape(-1, 2)
        return np.stack([flat.min(axis=0), flat.max(axis=0)])

    def digest(self) -> str:
        """SHA-256 of objects and traversals: tells whether a rebuilt world is the one written."""
        h = hashlib.sha256(self.parts.tobytes())
        h.update(self.kinds.tobytes())
        h.update(self.masks.tobytes())
        for season in SEASONS:
            for trip in self.traversals[season]:
                h.update(trip.stamps.tobytes())
                h.update(trip.poses.tobytes())
        return h.hexdigest()

    def truth(self) -> WorldTruth:
        """The exact change truth of this world (what ``load_truth`` reads back)."""
        from toolkit.sim.truth import WorldTruth

        return WorldTruth.from_world(self)

    # ------------------------------------------------------------------ ray casting
    def _object_reflectivity(self) -> np.ndarray:
        base = np.array([KINDS[k].reflectivity for k in KIND_NAMES], np.float64)[self.kinds]
        # A fixed per-object +-15% variation (paint, material), derived from the id alone.
        frac = (np.arange(self.n_objects) * 0.6180339887) % 1.0
        refl = np.append(base * (0.85 + 0.3 * frac), float(KINDS["pedestrian"].reflectivity))
        return refl.astype(np.float32)

    def _road_raster(self) -> tuple[np.ndarray, np.ndarray]:
        lo = self.bounds()[0] - GROUND_MARGIN_M
        hi = self.bounds()[1] + GROUND_MARGIN_M
        shape = np.ceil((hi - lo) / ROAD_RASTER_M).astype(int)
        raster = np.zeros((int(shape[0]), int(shape[1])), dtype=bool)
        hw = self.config.road_half_width_m
        for (i, j), (k, m) in self.roads.edges():
            a, b = self.roads.nodes[i, j], self.roads.nodes[k, m]
            i0 = np.floor((np.minimum(a, b) - hw - lo) / ROAD_RASTER_M).astype(int)
            i1 = np.ceil((np.maximum(a, b) + hw - lo) / ROAD_RASTER_M).astype(int)
            gx, gy = np.meshgrid(np.arange(i0[0], i1[0]), np.arange(i0[1], i1[1]), indexing="ij")
            p = np.stack([gx, gy], axis=-1) * ROAD_RASTER_M + lo + ROAD_RASTER_M / 2
            d = b - a
            s = np.clip(((p - a) @ d) / (d @ d), 0.0, 1.0)
            near = np.linalg.norm(p - (a + s[..., None] * d), axis=-1) <= hw
            raster[gx[near], gy[near]] = True
        return raster, lo

    def scene(self, season: str) -> SceneTables:
        """The open3d ``RaycastingScene`` of ``season`` with its per-triangle tables.

        Built on first use: the ground mesh (past the scanner's range) + every object present
        in that season, as one geometry; porous kinds let rays through by their season's
        density (:data:`toolkit.sim.objects.DENSITY`).
        """
        season = season_name(season)
        if season not in self._scenes:
            import open3d as o3d

            parts = self.parts[self.present(season)[self.parts["obj"]]]
            verts, tris, rows = parts_mesh(parts)
            lo = self.bounds()[0] - GROUND_MARGIN_M
            hi = self.bounds()[1] + GROUND_MARGIN_M
            g_verts, g_tris = ground_mesh(self.terrain, lo, hi)
            verts = np.concatenate([g_verts, verts])
            tris = np.concatenate([g_tris, tris + len(g_verts)])
            rows = np.concatenate([np.full(len(g_tris), -1, np.int64), rows])
            owner = np.where(rows >= 0, parts["obj"][rows], 0)
            passes = np.zeros(len(KIND_NAMES), np.float32)
            depth = np.zeros(len(KIND_NAMES), np.float32)
            for name, density in DENSITY.items():
                passes[KIND_NAMES.index(name)] = 1.0 - density[SEASONS.index(season)]
                depth[KIND_NAMES.index(name)] = PENETRATION_M.get(name, 0.0)
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(
                o3d.core.Tensor.from_numpy(np.ascontiguousarray(verts)),
                o3d.core.Tensor.from_numpy(np.ascontiguousarray(tris)),
            )
            kinds = self.kinds[owner]
            self._scenes[season] = SceneTables(
                scene, owner, rows, part_columns(parts), passes[kinds], depth[kinds]
            )
        return self._scenes[season]

    def trace(
        self, season: str, T_world_sensor: np.ndarray, pedestrians: Pedestrians | None = None
    ) -> Trace:
        """Every ray of the pattern from ``T_world_sensor`` in ``season`` (before detection)."""
        T = np.asarray(T_world_sensor, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ConfigError(f"T_world_sensor must be a finite [4, 4] pose, got shape {T.shape}")
        return trace(
            self.scene(season), self.lidar, T, pedestrians=pedestrians, threads=self.threads
        )

    def reflectivity(self, tr: Trace) -> np.ndarray:
        """float32 ``[K]`` reflectivity (0-255 scale) of what each traced ray hit: the
        object's, or asphalt for ground on a road."""
        # Dynamic ids (>= 2^31) map onto the extra last entry: the pedestrian reflectivity.
        refl = self._reflectivity[np.minimum(tr.labels, self.n_objects)]
        ground = np.flatnonzero(tr.labels == 0)
        if self._road is None:
            self._road = self._road_raster()
        raster, lo = self._road
        # Raster coordinates in float32 relative to its corner (metres / ROAD_RASTER_M).
        scale = np.float32(1.0 / ROAD_RASTER_M)
        start = ((tr.origin[:2] - lo) / ROAD_RASTER_M).astype(np.float32)
        step = (
            np.take(tr.dirs[:, :2], tr.ray[ground], axis=0) * (tr.range_m[ground] * scale)[:, None]
        )
        ij = (step + start).astype(np.int32)
        np.clip(ij, 0, np.array(raster.shape, np.int32) - 1, out=ij)
        on_road = raster.ravel()[ij[:, 0] * np.int32(raster.shape[1]) + ij[:, 1]]
        refl[ground[on_road]] = ROAD_REFLECTIVITY
        return refl

    def detect(self, tr: Trace, rng: np.random.Generator | None = None) -> ScanReturns:
        """The returns of a trace as the sensor reports them.

        Detection model, glass, dropout and range noise drawn from ``rng``; without it,
        deterministic: detected when the probability is at least 50 %, no noise, no dropout.
        Intensity: reflectivity x (0.4 + 0.6 |cos incidence|) (+ 2-count noise from ``rng``).
        """
        cfg = self.config
        refl = self.reflectivity(tr)
        p = detection_probability(refl, tr.cos_incidence, tr.range_m, cfg.detection_range_m)
        glass = self._glass[np.minimum(tr.labels, self.n_objects)]
        p[glass] *= np.float32(cfg.glass_return)
        r = tr.range_m
        if rng is None:
            keep = p >= 0.5
        else:
            keep = rng.random(len(p), dtype=np.float32) < p * np.float32(1.0 - cfg.dropout)
            if cfg.range_noise_m > 0:
                noise = rng.standard_normal(len(r), dtype=np.float32)
                r = r + np.float32(cfg.range_noise_m) * noise
        keep &= (r >= cfg.min_range_m) & (r <= cfg.max_range_m)
        sel = np.flatnonzero(keep)
        ray = tr.ray[sel]
        velo = np.take(self.lidar.directions32, ray, axis=0) * np.take(r, sel)[:, None]
        value = refl[sel] * (0.4 + 0.6 * tr.cos_incidence[sel])
        if rng is not None:
            value += 2.0 * rng.standard_normal(len(value), dtype=np.float32)
        intensity = np.clip(np.rint(value), 0, 255).astype(np.uint8)
        laser = self.lidar.laser[ray]
        return ScanReturns(
            velo, intensity, tr.labels[sel], laser, ray, self.lidar.T_sensor_velodyne
        )

    def cast(
        self,
        season: str,
        T_world_sensor: np.ndarray,
        *,
        rng: np.random.Generator | None = None,
        pedestrians: Pedestrians | None = None,
    ) -> ScanReturns:
        """The returns of one scan in ``season`` (see :meth:`detect`)."""
        return self.detect(self.trace(season, T_world_sensor, pedestrians), rng)

    def raycast(
        self,
        season: str,
        T_world_sensor: np.ndarray,
        *,
        rng: np.random.Generator | None = None,
        pedestrians: Pedestrians | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """What the scanner sees from ``T_world_sensor`` in ``season``.

        Args:
            season: NCLT date or label (``"WI"``, ``"SP"``, ``"SU"``, ``"AU"``).
            T_world_sensor: ``[4, 4]`` pose of the z-up sensor (NCLT body) frame, whose
                origin sits ``config.body_height_m`` above the ground for the simulated poses.
            rng: draw detection, dropout and range / intensity noise from this generator
                (default: none, the deterministic scan).
            pedestrians: dynamic objects to add (default: none).
        Returns:
            points float32 ``[N, 4]`` (x, y, z in the sensor frame [m], intensity 0-255) and
            labels int64 ``[N]`` (object id of each return), in firing order.
        """
        with single_thread_blas():
            scan = self.cast(season, T_world_sensor, rng=rng, pedestrians=pedestrians)
        return scan.points(), scan.labels

    # ------------------------------------------------------------------ simulated scans
    def pedestrians(self, season: str, traversal: int, index: int) -> Pedestrians:
        """The pedestrians around scan ``index`` of a traversal (sidewalks, some crossing)."""
        season = season_name(season)
        rng = self._rng(_SCAN, SEASONS.index(season), traversal, index, 1)
        trip = self.traversals[season][traversal]
        n = min(int(rng.poisson(self.config.pedestrians_per_scan)), MAX_PEDESTRIANS)
        d_arc = rng.uniform(-30.0, 30.0, n)
        hw, walk = self.config.road_half_width_m, self.config.sidewalk_m
        lateral = rng.choice([-1.0, 1.0], n) * rng.uniform(hw + 0.3, hw + walk - 0.3, n)
        crossing = (rng.random(n) < 0.15) & (np.abs(d_arc) > 5.0)
        lateral[crossing] = rng.uniform(-hw + 0.5, hw - 0.5, int(crossing.sum()))
        xy, heading = self.roads.at(trip.route_arc[index] + d_arc)
        xy = xy + lateral[:, None] * np.stack([-np.sin(heading), np.cos(heading)], axis=1)
        # A footpath traversal walks among them: nobody stands within 1 m of the sensor (the
        # rays would start inside them). Road traversals never come that near a sidewalk.
        near = np.linalg.norm(xy - trip.poses[index, :2, 3], axis=1) < 1.0
        if near.any():
            step = np.where(d_arc[near] < 0, -2.5, 2.5)
            moved, h = self.roads.at(trip.route_arc[index] + d_arc[near] + step)
            normal = np.stack([-np.sin(h), np.cos(h)], axis=1)
            xy[near] = moved + lateral[near, None] * normal
        radius = rng.uniform(0.2, 0.3, n)
        height = rng.uniform(1.55, 1.9, n)
        ids = dynamic_ids(season, traversal, index, n)
        return Pedestrians(xy, radius, height, ids, self.terrain.height(xy))

    def scan(self, season: str, traversal: int, index: int) -> ScanReturns:
        """Scan ``index`` of a traversal as written: detection, noise, pedestrians."""
        season = season_name(season)
        trip = self.traversals[season][traversal]
        rng = self._rng(_SCAN, SEASONS.index(season), traversal, index, 0)
        tr = self.trace(season, trip.poses[index], self.pedestrians(season, traversal, index))
        return self.detect(tr, rng)

    def simulate_scan(
        self, season: str, traversal: int, index: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`scan` as arrays: points float32 ``[N, 4]`` (sensor frame + intensity), labels
        int64 ``[N]`` and the laser (beam) index uint8 ``[N]`` of each return."""
        scan = self.scan(season, traversal, index)
        return scan.points(), scan.labels, scan.laser


def dynamic_ids(season: str, traversal: int, index: int, count: int) -> np.ndarray:
    """Ids of the ``count`` pedestrians of one scan: unique over the whole world."""
    key = (SEASONS.index(season) * 32 + traversal) * 65536 + index
    return DYNAMIC_ID_MIN + key * MAX_PEDESTRIANS + np.arange(count, dtype=np.int64)
