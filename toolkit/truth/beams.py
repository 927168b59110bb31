"""A spinning LiDAR's beam pattern and its range image: how a pasted object is resampled to
the live sensor's rings and how its occlusion shadow is carved (a z-buffer).

The pattern is read off a real scan (:func:`beam_pattern`): the elevation rings are the peaks
of the histogram of point elevations (a spinning LiDAR fires each laser at one elevation, so
its returns pile up on a few dozen angles), the azimuth step is a full turn over the returns of
a well-filled ring. A point's range-image pixel is (nearest ring, azimuth bin).

:func:`render_object` is the z-buffer (Real3D-Aug, MultiTest and Chamelion carve the shadow
behind an inserted object the same way): every pixel the object's points cover (each point
splatted over the angles its ``splat_m`` disc subtends) takes the nearest object range; a pixel
where the scan already has a return nearer than that (minus ``margin_m``) keeps the scan's
return (the object is hidden there), every other covered pixel gets one new return on the ring
at the object's range, and the scan's returns in those pixels are removed (the beam now stops
at the object). One return per beam and firing, as the sensor gives.

Frames: sensor frame, metres, x forward, y left, z up; angles in radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.core.errors import ConfigError


@dataclass(frozen=True)
class BeamPattern:
    """Elevation rings and azimuth step of a spinning LiDAR.

    Attributes:
        elevations_rad: float64 ``[R]`` sorted ring elevations.
        azimuth_step_rad: azimuth between two firings of one laser.
    """

    elevations_rad: np.ndarray
    azimuth_step_rad: float

    def __post_init__(self) -> None:
        e = np.asarray(self.elevations_rad, dtype=np.float64)
        if e.ndim != 1 or len(e) < 1 or np.any(np.diff(e) <= 0):
            raise ConfigError("a beam pattern needs at least one ring, elevations increasing")
        if not 0 < self.azimuth_step_rad < np.pi:
            raise ConfigError(f"azimuth step {self.azimuth_step_rad} rad is not in (0, pi)")

    @property
    def n_azimuth(self) -> int:
        return max(1, round(2 * np.pi / self.azimuth_step_rad))

    def pixels(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(ring, column, range_m)`` of sensor-frame points ``[N, 3+]``: nearest ring and
        azimuth bin (``int64 [N]`` each) and the range ``float64 [N]``."""
        xyz = np.asarray(xyz, dtype=np.float64)[:, :3]
        rng = np.linalg.norm(xyz, axis=1)
        el = np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1]))
        return self.ring_of(el), self.column_of(np.arctan2(xyz[:, 1], xyz[:, 0])), rng

    def ring_of(self, elevation_rad: np.ndarray) -> np.ndarray:
        e = self.elevations_rad
        i = np.clip(np.searchsorted(e, elevation_rad), 1, max(1, len(e) - 1))
        if len(e) == 1:
            return np.zeros(len(elevation_rad), dtype=np.int64)
        lower_nearer = np.abs(elevation_rad - e[i - 1]) <= np.abs(e[i] - elevation_rad)
        return np.where(lower_nearer, i - 1, i).astype(np.int64)

    def column_of(self, azimuth_rad: np.ndarray) -> np.ndarray:
        n = self.n_azimuth
        return (np.floor((azimuth_rad + np.pi) / (2 * np.pi) * n).astype(np.int64)) % n

    def column_azimuth(self, column: np.ndarray) -> np.ndarray:
        """Azimuth [rad] of a column's centre."""
        return (np.asarray(column) + 0.5) * (2 * np.pi / self.n_azimuth) - np.pi


def beam_pattern(
    points: np.ndarray, bin_deg: float = 0.05, min_share: float = 0.002, min_gap_deg: float = 0.25
) -> BeamPattern:
    """The beam pattern of a real scan ``[N, 3+]`` (sensor frame; module docstring).

    Args:
        bin_deg: histogram bin of the elevations.
        min_share: a ring holds at least this share of the scan's points.
        min_gap_deg: two rings are at least this far apart (the weaker peak is dropped).
            0.25 deg: the KITTI HDL-64E's 64 lasers lie 0.33-0.5 deg apart (upper and lower
            block); at 0.2 deg its frames read 67-75 rings, at 0.25 deg 60-64. Scans whose
            frame origin is not the optical centre (BALM's body frame) smear the rings: the
            pattern then holds the clearest ones only (26-66 there).
    Raises:
        ConfigError: no ring found (fewer than 100 points, or no elevation peak).
    """
    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    if len(xyz) < 100:
        raise ConfigError(f"a beam pattern needs a scan of at least 100 points, got {len(xyz)}")
    el = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
    lo, hi = np.floor(el.min()) - bin_deg, np.ceil(el.max()) + bin_deg
    counts, edges = np.histogram(el, bins=max(1, round((hi - lo) / bin_deg)), range=(lo, hi))
    padded = np.pad(counts, 1)
    peak = (counts >= padded[:-2]) & (counts > padded[2:]) & (counts >= min_share * len(el))
    order = np.argsort(-counts[peak], kind="stable")
    candidates = np.flatnonzero(peak)[order]
    chosen: list[int] = []
    gap = min_gap_deg / bin_deg
    for c in candidates:  # strongest first; a weaker peak near a stronger one is its shoulder
        if all(abs(c - k) >= gap for k in chosen):
            chosen.append(int(c))
    if not chosen:
        raise ConfigError("no elevation ring found in the scan (is it a spinning LiDAR's?)")
    rings = np.sort(np.array(chosen))
    # ring elevation: the mean elevation of the points in the peak's bin and its neighbours
    elevations = []
    for c in rings:
        sel = (el >= edges[max(c - 1, 0)]) & (el < edges[min(c + 2, len(edges) - 1)])
        elevations.append(el[sel].mean())
    elevations_rad = np.radians(np.unique(np.round(elevations, 6)))
    pattern = BeamPattern(elevations_rad, np.radians(0.2))
    ring = pattern.ring_of(np.radians(el))
    per_ring = np.bincount(ring, minlength=len(elevations_rad))
    full = float(np.quantile(per_ring, 0.9))  # a well-filled ring: dropouts thin the others
    return BeamPattern(elevations_rad, float(2 * np.pi / max(full, 8.0)))


def covered_pixels(
    xyz: np.ndarray, pattern: BeamPattern, splat_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The range-image pixels that points ``[N, 3+]`` cover, each splatted over the angles a
    disc of radius ``splat_m`` subtends at its range: ``(ring, column, range_m)`` per covered
    (pixel, point) pair, several per point."""
    xyz = np.asarray(xyz, dtype=np.float64)[:, :3]
    if not len(xyz):
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0)
    rng = np.maximum(np.linalg.norm(xyz, axis=1), 1e-6)
    el = np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1]))
    az = np.arctan2(xyz[:, 1], xyz[:, 0])
    half = np.minimum(splat_m / rng, 0.5)  # angular radius of the disc
    e = pattern.elevations_rad
    lo = np.searchsorted(e, el - half, side="left")
    hi = np.searchsorted(e, el + half, side="right")  # rings lo..hi-1 inside the disc
    step = 2 * np.pi / pattern.n_azimuth
    c_lo = np.floor((az - half + np.pi) / step).astype(np.int64)
    c_hi = np.floor((az + half + np.pi) / step).astype(np.int64)
    rings, cols, ranges = [], [], []
    for dk in range(int((hi - lo).max(initial=0))):
        k = lo + dk
        ok_k = k < hi
        for dc in range(int((c_hi - c_lo).max(initial=0)) + 1):
            c = c_lo + dc
            centre = (c + 0.5) * step - np.pi
            ok = ok_k & (c <= c_hi)
            kk = np.minimum(k, len(e) - 1)
            # keep the pixels whose direction lies inside the disc (a circle, not its box)
            d_el, d_az = e[kk] - el, (centre - az) * np.cos(el)
            ok &= d_el**2 + d_az**2 <= half**2 + (0.5 * step * np.cos(el)) ** 2
            rings.append(kk[ok])
            cols.append(c[ok] % pattern.n_azimuth)
            ranges.append(rng[ok])
    if not rings:  # every point above the top ring or below the bottom one
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0)
    return np.concatenate(rings), np.concatenate(cols), np.concatenate(ranges)


@dataclass(frozen=True)
class Rendered:
    """An object rendered into a scan (:func:`render_object`).

    Attributes:
        points: float32 ``[K, 3]`` the object's new returns, on the rings (sensor frame).
        hidden: bool ``[N]`` the scan's returns the object hides (to remove).
    """

    points: np.ndarray
    hidden: np.ndarray


def render_object(
    scan_xyz: np.ndarray,
    object_xyz: np.ndarray,
    pattern: BeamPattern,
    splat_m: float = 0.1,
    margin_m: float = 0.1,
) -> Rendered:
    """Resample an object ``[M, 3+]`` (sensor frame) to the scan's beams and carve its
    shadow from the scan ``[N, 3+]`` (the z-buffer of the module docstring)."""
    scan_ring, scan_col, scan_r = pattern.pixels(scan_xyz)
    width = pattern.n_azimuth
    n_pix = len(pattern.elevations_rad) * width
    nearest_scan = np.full(n_pix, np.inf)
    np.minimum.at(nearest_scan, scan_ring * width + scan_col, scan_r)
    ring, col, r = covered_pixels(object_xyz, pattern, splat_m)
    nearest_obj = np.full(n_pix, np.inf)
    np.minimum.at(nearest_obj, ring * width + col, r)
    kept = np.flatnonzero(np.isfinite(nearest_obj) & (nearest_scan >= nearest_obj - margin_m))
    hidden = np.zeros(n_pix, dtype=bool)
    hidden[kept] = True
    k, c = kept // width, kept % width
    el, az, rr = pattern.elevations_rad[k], pattern.column_azimuth(c), nearest_obj[kept]
    pts = np.stack(
        [rr * np.cos(el) * np.cos(az), rr * np.cos(el) * np.sin(az), rr * np.sin(el)], axis=1
    )
    return Rendered(pts.astype(np.float32), hidden[scan_ring * width + scan_col])


__all__ = ["BeamPattern", "Rendered", "beam_pattern", "covered_pixels", "render_object"]
