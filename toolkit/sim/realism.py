"""Realism statistics of LiDAR scans: what the synthetic world is calibrated against.

The quality figures of mapdiag are measured on the synthetic campus, so the campus must look to
the seeds' representation like a real scan does. These statistics say how much it does, for any
session or file (simulated or real):

- points per scan;
- BEV occupancy: the fraction of non-zero pixels of :func:`toolkit.image.bev.mnth_image` in the
  seeds' band (0.5-1.5 m above ground) at the ``cpu`` and ``wide`` presets;
- the histogram of horizontal ranges;
- the return rate of each laser (beam), where the files carry laser ids: returns per firing,
  lasers ordered by the median elevation of their returns (the beam's elevation for
  distant returns), so sensors whose laser ids are not in elevation order compare.

``python benchmarks/bench_realism.py`` prints them for the simulated world beside the real
32-beam Argoverse 1 sweep and the KITTI HDL-64E scans of ``shared/data``.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from toolkit.core.errors import ScanError
from toolkit.image.bev import mnth_image, preset

#: Horizontal range bins of the histogram [m].
RANGE_EDGES_M = (0.0, 5.0, 10.0, 20.0, 40.0, 80.0, np.inf)
#: BEV presets the occupancy is measured at.
OCCUPANCY_PRESETS = ("cpu", "wide")


@dataclass(frozen=True)
class Cloud:
    """One scan for the statistics: float32 ``[N, 4]`` points (x, y, z, intensity) in a
    level z-up sensor frame, its height above ground ``height_offset_m`` (z + offset =
    height above ground), and the laser index of each point (``[N]``, or None)."""

    points: np.ndarray
    height_offset_m: float
    laser: np.ndarray | None = None


@dataclass(frozen=True)
class RealismStats:
    """Statistics of a set of scans (means over scans; fractions in [0, 1])."""

    name: str
    sensor: str
    scans: int
    points_per_scan: float
    occupancy: dict[str, float]
    occupancy_std: dict[str, float]
    range_fraction: tuple[float, ...]
    laser_rate: tuple[float, ...] | None
    median_range_m: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def row(self) -> list[str]:
        occ = [f"{100 * self.occupancy[p]:.2f}%" for p in OCCUPANCY_PRESETS]
        return [self.name, self.sensor, str(self.scans), f"{self.points_per_scan:,.0f}", *occ]


def occupancy(points: np.ndarray, height_offset_m: float, name: str = "cpu") -> float:
    """Fraction of non-zero pixels of the MNTH image of ``points`` at BEV preset ``name``."""
    image = bev_image(Cloud(points, height_offset_m), name)
    return float(np.count_nonzero(image)) / image.size


def realism_stats(
    clouds: Iterable[Cloud], name: str, sensor: str, firings: int | None = None, lasers: int = 32
) -> RealismStats:
    """Statistics of ``clouds`` (see the module docstring).

    Args:
        firings: rays each laser id fires per scan (a turn's firings times the sensors that
            share the laser ids), for the per-laser return rate; None leaves it out.
        lasers: laser ids ``0 .. lasers - 1``.
    Raises:
        ValueError: no clouds.
    """
    counts: list[int] = []
    occ: dict[str, list[float]] = {p: [] for p in OCCUPANCY_PRESETS}
    hist = np.zeros(len(RANGE_EDGES_M) - 1)
    per_laser = np.zeros(lasers)
    elevation: list[list[np.ndarray]] = [[] for _ in range(lasers)]
    has_laser = firings is not None
    medians: list[float] = []
    for cloud in clouds:
        pts = cloud.points
        counts.append(len(pts))
        for p in OCCUPANCY_PRESETS:
            occ[p].append(occupancy(pts, cloud.height_offset_m, p))
        r = np.hypot(pts[:, 0], pts[:, 1])
        hist += np.histogram(r, bins=RANGE_EDGES_M)[0]
        medians.append(float(np.median(r)))
        if cloud.laser is None:
            has_laser = False
        elif has_laser:
            ids = cloud.laser.astype(np.int64)
            per_laser += np.bincount(ids, minlength=lasers)[:lasers]
            sample = slice(None, None, max(1, len(ids) // 8000))  # a sample is enough
            elev = np.arctan2(pts[sample, 2], r[sample])
            for k in range(lasers):
                elevation[k].append(elev[ids[sample] == k])
    if not counts:
        raise ValueError(f"realism_stats({name!r}): no scans")
    rate = None
    if has_laser and firings:
        medians_k = [np.concatenate(e) for e in elevation]
        order = np.argsort([np.median(e) if len(e) else np.inf for e in medians_k])
        rate = tuple((per_laser[order] / (len(counts) * firings)).tolist())
    return RealismStats(
        name=name,
        sensor=sensor,
        scans=len(counts),
        points_per_scan=float(np.mean(counts)),
        occupancy={p: float(np.mean(v)) for p, v in occ.items()},
        occupancy_std={p: float(np.std(v)) for p, v in occ.items()},
        range_fraction=tuple((hist / max(hist.sum(), 1)).tolist()),
        laser_rate=rate,
        median_range_m=float(np.median(medians)),
    )


def session_clouds(root: Path | str, session: str, every: int = 1) -> Iterable[Cloud]:
    """Every ``every``-th scan of an NCLT-layout session (simulated or real), levelled by its
    pose, with its laser ids read from the raw records.

    The height offset is the simulator's ``body_height_m`` where ``root/sim/config.json``
    exists, else the ground estimate of :func:`toolkit.image.preprocess.estimate_height_offset`.
    """
    from toolkit.datasets import open_session
    from toolkit.datasets.nclt import read_velodyne_sync
    from toolkit.image.preprocess import default_height_offset
    from toolkit.image.stacks import level_points

    root = Path(root)
    sess = open_session("nclt", root, session)
    offset = default_height_offset(root, "nclt", sess)
    for i in range(0, len(sess), max(1, int(every))):
        scan = sess[i]
        laser = read_velodyne_sync(sess.paths[i])[:, 4].astype(np.int64)
        yield Cloud(level_points(scan.points, scan.pose), offset, laser)


def ground_offset(points: np.ndarray, percentile: float = 5.0) -> float:
    """Sensor height above ground of a scan without a known mount: minus the ``percentile``-th
    percentile of z within 3-30 m (ground dominates the lowest returns there)."""
    r = np.hypot(points[:, 0], points[:, 1])
    near = points[(r > 3.0) & (r < 30.0), 2]
    return -float(np.percentile(near if len(near) > 100 else points[:, 2], percentile))


def read_ply_vertices(path: Path | str) -> np.ndarray:
    """The vertex table of a binary little-endian PLY file as a structured array (every
    property, laser ids included, which open3d's reader drops).

    Raises:
        ScanError: not a binary little-endian PLY with one vertex element of scalar properties.
    """
    path = Path(path)
    types = {"float": "<f4", "double": "<f8", "uchar": "u1", "char": "i1", "ushort": "<u2",
             "short": "<i2", "uint": "<u4", "int": "<i4"}  # fmt: skip
    data = path.read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise ScanError(path, "not a PLY file (no 'ply' magic / 'end_header')")
    header = data[:end].decode("ascii", "replace").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise ScanError(path, "only binary little-endian PLY is supported here")
    fields: list[tuple[str, str]] = []
    count = -1
    for line in header:
        words = line.split()
        if words[:2] == ["element", "vertex"]:
            count = int(words[2])
        elif words[:1] == ["element"] and count >= 0:
            break
        elif words[:1] == ["property"] and count >= 0:
            if words[1] not in types:
                raise ScanError(path, f"unsupported PLY property type {words[1]!r}")
            fields.append((words[2], types[words[1]]))
    dtype = np.dtype(fields)
    body = data[end + len(b"end_header\n") :]
    if count < 0 or len(body) < count * dtype.itemsize:
        raise ScanError(path, f"truncated PLY: {count} vertices of {dtype.itemsize} B expected")
    return np.frombuffer(body, dtype=dtype, count=count)


def file_cloud(path: Path | str, height_offset_m: float | None = None) -> Cloud:
    """A real scan file (KITTI ``.bin`` float32 ``[N, 4]``, or PLY with optional
    ``laser_number``) as a :class:`Cloud`; without ``height_offset_m`` the ground is the 5th
    percentile of z (:func:`ground_offset`)."""
    path = Path(path)
    laser = None
    if path.suffix.lower() == ".ply":
        table = read_ply_vertices(path)
        names = table.dtype.names or ()
        points = np.zeros((len(table), 4), np.float32)
        for k, name in enumerate(("x", "y", "z", "intensity")):
            if name in names:
                points[:, k] = table[name]
        if "laser_number" in names:
            laser = table["laser_number"].astype(np.int64)
    else:
        points = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    offset = ground_offset(points) if height_offset_m is None else float(height_offset_m)
    return Cloud(points, offset, laser)


def render_table(stats: Sequence[RealismStats]) -> str:
    """The realism table: points, occupancy, ranges and laser shares per row."""
    edges = RANGE_EDGES_M
    bins = [f"{edges[k]:g}-{edges[k + 1]:g}" for k in range(len(edges) - 1)]
    head = ["scans", "sensor", "n", "points/scan", "occ cpu", "occ wide"]
    lines = ["  ".join(f"{h:>12s}" for h in head) + "  ranges [m] " + " ".join(bins)]
    for s in stats:
        ranges = " ".join(f"{100 * f:4.1f}%" for f in s.range_fraction)
        lines.append("  ".join(f"{c:>12s}" for c in s.row()) + "  " + ranges)
    lines.append("returns per firing of each laser [%], lowest beam first:")
    for s in stats:
        if s.laser_rate is not None:
            rate = " ".join(f"{100 * v:.0f}" for v in s.laser_rate)
            lines.append(f"  {s.name}: {rate}")
    return "\n".join(lines)


#: Firings per turn: VLP-32C at 10 Hz (0.2 deg, Argoverse 1's two sensors), HDL-32E at 10 Hz
#: (a firing every 46.08 us).
VLP32C_FIRINGS, HDL32E_FIRINGS = 1800, 2170
#: The real scans of ``shared/data`` compared against: folder, file pattern, name, sensor, height
#: of the sensor above ground (None: the 5th height percentile), firings per laser id.
REAL_SCANS = (
    ("argoverse1_single_sweep", "*.ply", "Argoverse 1 (real)", "2x VLP-32C", None,
     2 * VLP32C_FIRINGS),
    ("kitti09_seq09_f3_f10-14/velodyne", "*.bin", "KITTI 09 (real)", "HDL-64E", 1.73, None),
)  # fmt: skip


def default_real_data() -> Path | None:
    """The folder of real sample scans: ``$MAPDIAG_SHARED_DATA``, else ``shared/data`` beside
    the repository (this project's layout), else None."""
    env = os.environ.get("MAPDIAG_SHARED_DATA")
    path = Path(env) if env else Path(__file__).resolve().parents[3] / "shared" / "data"
    return path if path.is_dir() else None


def real_clouds(shared: Path) -> list[tuple[str, str, int | None, list[Cloud]]]:
    """``(name, sensor, firings, clouds)`` of every :data:`REAL_SCANS` entry found under
    ``shared``."""
    out = []
    for folder, pattern, name, sensor, height, firings in REAL_SCANS:
        files = sorted((shared / folder).glob(pattern))
        if files:
            out.append((name, sensor, firings, [file_cloud(f, height) for f in files]))
    return out


def realism_rows(
    root: Path | str, every: int = 20, shared: Path | None = None
) -> tuple[list[RealismStats], dict[str, np.ndarray]]:
    """The realism table of an NCLT-layout root (one row per session, every ``every``-th scan)
    beside the real scans under ``shared``, and one BEV image (``cpu`` preset) per row's first
    scan, for a figure of real beside simulated."""
    from toolkit.datasets import list_sessions

    rows, images = [], {}
    for session in list_sessions("nclt", root):
        clouds = list(session_clouds(root, session, every))
        rows.append(realism_stats(clouds, session, "HDL-32E", firings=HDL32E_FIRINGS))
        images[session] = bev_image(clouds[len(clouds) // 2])
    for name, sensor, firings, clouds in real_clouds(shared) if shared else []:
        rows.append(realism_stats(clouds, name, sensor, firings=firings))
        images[name] = bev_image(clouds[0])
    return rows, images


def bev_image(cloud: Cloud, name: str = "cpu") -> np.ndarray:
    """The MNTH image of a cloud at BEV preset ``name``."""
    return mnth_image(cloud.points, preset(name, height_offset_m=float(cloud.height_offset_m)))
