"""Simulated Velodyne HDL-32E: ray generation, open3d ray casting, pedestrians, noise, intensity.

Rays are generated in the NCLT *Velodyne* frame (its z axis points down, NCLT calibration), 32
beams evenly from -30.67 to +10.67 deg elevation (HDL-32E data sheet) times one firing per
``azimuth_step_deg``, ordered azimuth-major like the sensor's packets (all beams of a firing,
then the next firing); ``laser`` is the beam index, 0 = lowest. The rays are turned into the
world with ``T_world_sensor @ T_sensor_velodyne`` and cast against one open3d
``RaycastingScene`` per season; every triangle knows its object id, so every return carries
the id of what it hit. Pedestrians are vertical cylinders intersected analytically with only
the rays of the firings inside their azimuth window (a per-scan scene with the pedestrians
cost ~1.2 ms per scan to build and cast, measured; the analytic test on ~1k rays ~0.05 ms).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.datasets.nclt import sensor_from_velodyne
from toolkit.sim.config import SimConfig


@dataclass(frozen=True)
class Pedestrians:
    """Vertical cylinders standing on the ground: ``xy [P, 2]`` world, ``radius``, ``height``
    ``[P]`` (m) and their dynamic object ``ids`` int64 ``[P]``."""

    xy: np.ndarray
    radius: np.ndarray
    height: np.ndarray
    ids: np.ndarray

    @classmethod
    def none(cls) -> Pedestrians:
        return cls(np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0, np.int64))

    def __len__(self) -> int:
        return len(self.ids)


@dataclass(frozen=True)
class Hits:
    """Returns of one scan, in ray order: ``ray [K]`` index into the pattern, float32 ``range_m [K]``,
    object ``labels`` int64 ``[K]``, ``cos_incidence [K]`` (|cos| between ray and surface)."""

    ray: np.ndarray
    range_m: np.ndarray
    labels: np.ndarray
    cos_incidence: np.ndarray


class Hdl32e:
    """The scan pattern (Velodyne frame) and the sensor mounting (NCLT calibration)."""

    def __init__(self, cfg: SimConfig) -> None:
        elev = np.radians(np.linspace(*cfg.elevation_deg, cfg.beams))
        azim = np.radians(np.arange(0.0, 360.0, cfg.azimuth_step_deg))
        a, e = np.meshgrid(azim, elev, indexing="ij")  # azimuth-major order
        # NCLT's Velodyne frame has z down: a beam above the horizon has a negative z.
        self.directions = np.stack(
            [np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), -np.sin(e)], axis=-1
        ).reshape(-1, 3)
        self._directions32 = self.directions.astype(np.float32)
        T = sensor_from_velodyne()
        self._rot32 = T[:3, :3].astype(np.float32)
        self._trans32 = T[:3, 3].astype(np.float32)
        self.laser = np.tile(np.arange(cfg.beams, dtype=np.uint8), len(azim))
        self.T_sensor_velodyne = sensor_from_velodyne()
        self.beams = cfg.beams
        self.firings = len(azim)
        # Sensor-frame azimuth of each firing (mean over its beams; the 0.8 deg mount tilt
        # spreads a firing by < 0.5 deg), to cull rays cheaply by azimuth.
        dirs_sensor = self.directions @ self.T_sensor_velodyne[:3, :3].T
        az = np.arctan2(dirs_sensor[:, 1], dirs_sensor[:, 0]).reshape(self.firings, self.beams)
        self.firing_azimuth = np.angle(np.exp(1j * az).mean(axis=1))
        # Firing azimuth runs clockwise seen from above in the z-up frame (the Velodyne frame
        # has z down), so the signed step is negative.
        turn = np.angle(np.exp(1j * np.diff(self.firing_azimuth))).mean()
        self.azimuth_step = float(np.sign(turn) * np.radians(cfg.azimuth_step_deg))
        self.min_range_m = cfg.min_range_m
        self.max_range_m = cfg.max_range_m
        self.range_noise_m = cfg.range_noise_m
        self.dropout = cfg.dropout

    def __len__(self) -> int:
        return len(self.directions)

    def rays_near(self, rays: np.ndarray, azimuth: float, half_width: float) -> np.ndarray:
        """Positions in ``rays`` (sorted ray indices) of the rays within ``half_width`` (rad)
        of sensor-frame ``azimuth``: whole firings, found by index arithmetic."""
        centre = np.angle(np.exp(1j * (azimuth - self.firing_azimuth[0]))) / self.azimuth_step
        k = int(np.ceil(half_width / abs(self.azimuth_step))) + 1
        lo, hi = int(np.floor(centre)) - k, int(np.ceil(centre)) + k
        if hi - lo + 1 >= self.firings:
            return np.arange(len(rays))
        spans = [(lo % self.firings, hi % self.firings)]
        if spans[0][0] > spans[0][1]:  # wraps past the last firing
            spans = [(spans[0][0], self.firings - 1), (0, spans[0][1])]
        out = [
            np.arange(*np.searchsorted(rays, [a * self.beams, (b + 1) * self.beams]))
            for a, b in spans
        ]
        return np.concatenate(out)

    def world_rays(
        self, T_world_sensor: np.ndarray, rays: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Origin ``[3]`` and unit directions ``[K, 3]`` (world) of the rays ``rays [K]``."""
        T_world_velo = np.asarray(T_world_sensor, dtype=np.float64) @ self.T_sensor_velodyne
        rot = T_world_velo[:3, :3].astype(np.float32)
        return T_world_velo[:3, 3], self._directions32[rays] @ rot.T

    def points_sensor(self, hits: Hits) -> np.ndarray:
        """``[K, 3]`` float32 return positions in the z-up sensor frame."""
        p_velo = self._directions32[hits.ray] * hits.range_m[:, None]
        return p_velo @ self._rot32.T + self._trans32


def cast(
    scene: object,
    triangle_owner: np.ndarray,
    lidar: Hdl32e,
    T_world_sensor: np.ndarray,
    *,
    rng: np.random.Generator | None = None,
    pedestrians: Pedestrians | None = None,
    threads: int = 0,
) -> Hits:
    """Cast the scan pattern from ``T_world_sensor`` into an open3d ``RaycastingScene``.

    Args:
        scene: ``open3d.t.geometry.RaycastingScene`` holding one geometry.
        triangle_owner: int64 ``[T]`` object id of each triangle of that geometry.
        lidar: the scan pattern.
        T_world_sensor: ``[4, 4]`` pose of the z-up sensor (NCLT body) frame.
        rng: if given, rays drop out with probability ``lidar.dropout`` and ranges get
            Gaussian noise of ``lidar.range_noise_m``; without it the scan is exact.
        pedestrians: dynamic cylinders to intersect as well.
        threads: open3d ray-casting threads (0 = all cores).
    Returns:
        the returns inside ``[min_range_m, max_range_m]``, in ray order.
    """
    import open3d as o3d

    if rng is not None and lidar.dropout > 0:
        rays = np.flatnonzero(rng.random(len(lidar)) >= lidar.dropout)
    else:
        rays = np.arange(len(lidar))
    origin, dirs = lidar.world_rays(T_world_sensor, rays)
    packed = np.empty((len(rays), 6), dtype=np.float32)
    packed[:, :3] = origin
    packed[:, 3:] = dirs
    out = scene.cast_rays(o3d.core.Tensor.from_numpy(packed), nthreads=threads)  # type: ignore[attr-defined]
    t = out["t_hit"].numpy()
    peds: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    if pedestrians is not None and len(pedestrians):
        t = t.copy()
        peds = _intersect_pedestrians(lidar, T_world_sensor, rays, origin, dirs, pedestrians, t)
    if rng is not None and lidar.range_noise_m > 0:
        t = t + np.float32(lidar.range_noise_m) * rng.standard_normal(len(t), dtype=np.float32)
    keep = np.flatnonzero((t >= lidar.min_range_m) & (t <= lidar.max_range_m))  # inf: no hit
    # A ray that only hit a pedestrian has an invalid primitive id: clip, then overwrite.
    prim = out["primitive_ids"].numpy()[keep]
    labels = np.take(triangle_owner, prim, mode="clip")
    normals = out["primitive_normals"].numpy()[keep]
    cos_inc = np.abs(np.einsum("ij,ij->i", normals, dirs[keep]))
    if peds is not None:
        where, ids, cos = peds
        pos = np.searchsorted(keep, where)
        ok = pos < len(keep)
        ok[ok] = keep[pos[ok]] == where[ok]
        labels[pos[ok]] = ids[ok]
        cos_inc[pos[ok]] = cos[ok]
    return Hits(rays[keep], t[keep], labels, cos_inc)


def _intersect_pedestrians(
    lidar: Hdl32e,
    T_world_sensor: np.ndarray,
    rays: np.ndarray,
    origin: np.ndarray,
    dirs: np.ndarray,
    peds: Pedestrians,
    t: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Side hits on vertical cylinders closer than ``t``: ``t`` is lowered in place.

    Only the side can be hit: the sensor (~1.46 m) is below a pedestrian's top and above the
    ground, so no ray reaches a cap from outside the cylinder first.

    Returns:
        sorted positions (into ``rays``) of the rays that hit a pedestrian, its id and the
        |cos| of the incidence angle, one entry per ray (the nearest pedestrian wins).
    """
    yaw = np.arctan2(T_world_sensor[1, 0], T_world_sensor[0, 0])
    found: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for k in range(len(peds)):
        rel = peds.xy[k] - origin[:2]
        dist = float(np.hypot(*rel))
        r = float(peds.radius[k])
        if dist <= r + 0.05:
            continue
        half = np.arcsin(min(r / dist, 1.0)) + np.radians(1.5)  # margin: the 0.8 deg mount roll
        sel = lidar.rays_near(rays, float(np.arctan2(rel[1], rel[0]) - yaw), half)
        if not len(sel):
            continue
        d = dirs[sel].astype(np.float64)
        ox, oy = -rel[0], -rel[1]  # ray origin relative to the cylinder axis
        qa = d[:, 0] ** 2 + d[:, 1] ** 2
        qb = 2 * (ox * d[:, 0] + oy * d[:, 1])
        qc = ox * ox + oy * oy - r * r
        disc = qb * qb - 4 * qa * qc
        ok = (disc >= 0) & (qa > 1e-12)
        th = np.full(len(sel), np.inf)
        th[ok] = (-qb[ok] - np.sqrt(disc[ok])) / (2 * qa[ok])
        z = origin[2] + th * d[:, 2]
        ok &= (th > 0) & (z >= 0.0) & (z <= peds.height[k]) & (th < t[sel])
        idx = sel[ok]
        t[idx] = th[ok]
        hx = ox + th[ok] * d[ok, 0]
        hy = oy + th[ok] * d[ok, 1]
        cos = np.abs(hx * d[ok, 0] + hy * d[ok, 1]) / r
        found.append((idx, np.full(len(idx), peds.ids[k], dtype=np.int64), cos))
    if not found:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32)
    where, ids, cos = (np.concatenate(parts) for parts in zip(*found))
    # A later hit on the same ray passed ``th < t``, so it is nearer: keep the last entry.
    _, first_from_end = np.unique(where[::-1], return_index=True)
    last = len(where) - 1 - first_from_end
    return where[last], ids[last], cos[last].astype(np.float32)
