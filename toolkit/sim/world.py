"""The synthetic world: roads, campus objects per season, traversals, and ray casting into it.

A :class:`World` is a pure function of ``(SimConfig, seed)``: every random draw comes from
``numpy.random.default_rng([seed, stream, ...])`` with a fixed stream per purpose, so
:func:`toolkit.sim.load_world` rebuilds exactly the world that was written, and a scan's
randomness (dropout, noise, pedestrians) depends only on which scan it is, never on the order
or the process in which scans are simulated.
"""

from __future__ import annotations

import hashlib
from typing import TYPE_CHECKING, Any

import numpy as np

from toolkit.errors import ConfigError
from toolkit.sim.campus import Campus, build_campus
from toolkit.sim.config import SEASONS, SimConfig, season_name
from toolkit.sim.lidar import Hdl32e, Hits, Pedestrians, cast
from toolkit.sim.objects import (
    DYNAMIC_ID_MIN,
    KIND_NAMES,
    KINDS,
    ROAD_REFLECTIVITY,
    parts_mesh,
)
from toolkit.sim.route import RoadNetwork, Traversal, build_roads, plan_sessions
from toolkit.sim.seasons import add_cars, add_furniture

if TYPE_CHECKING:
    from toolkit.sim.truth import WorldTruth

#: Random streams (second seed word) per purpose.
_ROADS, _CAMPUS, _MOVABLE, _PLAN, _SCAN = range(5)
#: Ground mesh reaches this far past the outermost intersections [m] (beyond max range).
GROUND_MARGIN_M = 150.0
#: Resolution of the road raster that gives ground hits on asphalt their reflectivity [m].
ROAD_RASTER_M = 0.5
#: Pedestrians per scan are capped (ids: 16 per scan in the dynamic range).
MAX_PEDESTRIANS = 16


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
        add_cars(objs, self.campus.slots.cars, config.car_occupancy, config.change_rate, movable)
        add_furniture(
            objs,
            self.campus.slots.furniture,
            config.furniture_occupancy,
            config.change_rate,
            movable,
        )
        self.parts = objs.table()
        self.kinds = np.asarray(objs.kinds, dtype=np.int64)
        self.masks = np.asarray(objs.masks, dtype=np.int64)
        self.traversals: dict[str, list[Traversal]] = plan_sessions(
            config, self.roads, self._rng(_PLAN)
        )
        self.lidar = Hdl32e(config)
        self._reflectivity = self._object_reflectivity()
        self._road: tuple[np.ndarray, np.ndarray] | None = None
        self._scenes: dict[str, tuple[Any, np.ndarray]] = {}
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
        base = np.array([KINDS[k][0] for k in KIND_NAMES], dtype=np.float64)[self.kinds]
        # A fixed per-object +-15% variation (paint, material), derived from the id alone.
        frac = (np.arange(self.n_objects) * 0.6180339887) % 1.0
        refl = np.append(base * (0.85 + 0.3 * frac), float(KINDS["pedestrian"][0]))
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

    def scene(self, season: str) -> tuple[Any, np.ndarray]:
        """The open3d ``RaycastingScene`` of ``season`` and the object id of each triangle.

        Built on first use: ground (two triangles past the scanner's range) + every object
        present in that season, as one geometry.
        """
        season = season_name(season)
        if season not in self._scenes:
            import open3d as o3d

            parts = self.parts[self.present(season)[self.parts["obj"]]]
            verts, tris, owner = parts_mesh(parts)
            lo = self.bounds()[0] - GROUND_MARGIN_M
            hi = self.bounds()[1] + GROUND_MARGIN_M
            ground = np.array(
                [
                    [lo[0], lo[1], 0.0],
                    [hi[0], lo[1], 0.0],
                    [hi[0], hi[1], 0.0],
                    [lo[0], hi[1], 0.0],
                ],
                dtype=np.float32,
            )
            verts = np.concatenate([ground, verts])
            tris = np.concatenate([np.array([[0, 1, 2], [0, 2, 3]], np.uint32), tris + 4])
            owner = np.concatenate([np.zeros(2, np.int64), owner])
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(
                o3d.core.Tensor.from_numpy(np.ascontiguousarray(verts)),
                o3d.core.Tensor.from_numpy(np.ascontiguousarray(tris)),
            )
            self._scenes[season] = (scene, owner)
        return self._scenes[season]

    def cast(
        self,
        season: str,
        T_world_sensor: np.ndarray,
        *,
        rng: np.random.Generator | None = None,
        pedestrians: Pedestrians | None = None,
    ) -> Hits:
        """Raw returns (see :func:`toolkit.sim.lidar.cast`) of one scan in ``season``."""
        T = np.asarray(T_world_sensor, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ConfigError(f"T_world_sensor must be a finite [4, 4] pose, got shape {T.shape}")
        scene, owner = self.scene(season)
        return cast(
            scene, owner, self.lidar, T, rng=rng, pedestrians=pedestrians, threads=self.threads
        )

    def intensity(
        self,
        hits: Hits,
        xyz_sensor: np.ndarray,
        T_world_sensor: np.ndarray,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        """uint8 ``[K]``: object reflectivity x (0.4 + 0.6 |cos incidence|), asphalt on roads.

        ``xyz_sensor [K, 3]`` are the returns in the sensor frame at ``T_world_sensor``.
        """
        # Dynamic ids (>= 2^31) map onto the extra last entry: the pedestrian reflectivity.
        refl = self._reflectivity[np.minimum(hits.labels, self.n_objects)]
        ground = np.flatnonzero(hits.labels == 0)
        if self._road is None:
            self._road = self._road_raster()
        raster, lo = self._road
        T = T_world_sensor
        xy = xyz_sensor[ground] @ T[:2, :3].T + T[:2, 3]
        ij = ((xy - lo) / ROAD_RASTER_M).astype(np.int64)
        np.clip(ij, 0, np.array(raster.shape) - 1, out=ij)
        on_road = raster.ravel()[ij[:, 0] * raster.shape[1] + ij[:, 1]]
        refl[ground[on_road]] = ROAD_REFLECTIVITY
        value = refl * (0.4 + 0.6 * hits.cos_incidence)
        if rng is not None:
            value += 2.0 * rng.standard_normal(len(value), dtype=np.float32)
        np.rint(value, out=value)
        np.clip(value, 0, 255, out=value)
        return value.astype(np.uint8)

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
            rng: apply dropout and range / intensity noise from this generator (default: none,
                the exact scan).
            pedestrians: dynamic objects to add (default: none).
        Returns:
            points float32 ``[N, 4]`` (x, y, z in the sensor frame [m], intensity 0-255) and
            labels int64 ``[N]`` (object id of each return), in firing order.
        """
        hits = self.cast(season, T_world_sensor, rng=rng, pedestrians=pedestrians)
        return self._points(hits, np.asarray(T_world_sensor, dtype=np.float64), rng), hits.labels

    def _points(self, hits: Hits, T: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        points = np.empty((len(hits.ray), 4), dtype=np.float32)
        xyz = self.lidar.points_sensor(hits)
        points[:, :3] = xyz
        points[:, 3] = self.intensity(hits, xyz, T, rng)
        return points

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
        radius = rng.uniform(0.2, 0.3, n)
        height = rng.uniform(1.55, 1.9, n)
        return Pedestrians(xy, radius, height, dynamic_ids(season, traversal, index, n))

    def simulate_scan(
        self, season: str, traversal: int, index: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Scan ``index`` of a traversal as written: noise, dropout, pedestrians.

        Returns:
            points float32 ``[N, 4]`` (sensor frame + intensity), labels int64 ``[N]`` and the
            laser (beam) index uint8 ``[N]`` of each return.
        """
        season = season_name(season)
        trip = self.traversals[season][traversal]
        rng = self._rng(_SCAN, SEASONS.index(season), traversal, index, 0)
        peds = self.pedestrians(season, traversal, index)
        pose = trip.poses[index]
        hits = self.cast(season, pose, rng=rng, pedestrians=peds)
        return self._points(hits, pose, rng), hits.labels, self.lidar.laser[hits.ray]


def dynamic_ids(season: str, traversal: int, index: int, count: int) -> np.ndarray:
    """Ids of the ``count`` pedestrians of one scan: unique over the whole world."""
    key = (SEASONS.index(season) * 32 + traversal) * 65536 + index
    return DYNAMIC_ID_MIN + key * MAX_PEDESTRIANS + np.arange(count, dtype=np.int64)
