"""Reader throughput: MB/s and scans/s per format, beside a plain read of the same bytes.

NCLT: synthetic ~70k-point velodyne_sync files written to a temp dir (NCLT's HDL-32E gives
about that many points per scan). KITTI: the real sequence-09 scans. PCD: the real BALM scans.
Both from ``<project>/../shared/data`` (or ``$MAPDIAG_SHARED_DATA``); a missing folder is
reported and skipped. Each row is timed after a warm-up pass (files in the page cache), best of
``--repeats`` passes, so the ratio column compares decoding cost with reading bytes from memory.

Columns: ``decode`` = the format's file reader alone (read_velodyne_sync / read_bin /
read_cloud); ``session`` = ``session[i]`` (decode + frame conversion + validation);
``bytes`` = ``Path.read_bytes`` of the same files; ``x bytes`` = session time / bytes time.

Run: ``.venv/bin/python benchmarks/bench_readers.py [--repeats 3]``
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from toolkit.datasets import open_session
from toolkit.datasets.kitti import read_bin
from toolkit.datasets.nclt import read_velodyne_sync, write_groundtruth, write_velodyne_sync
from toolkit.datasets.pcd import read_cloud
from toolkit.datasets.scan import Session

SHARED = Path(
    os.environ.get("MAPDIAG_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
)


def best_of(repeats: int, fn: Callable[[], object]) -> float:
    fn()  # warm-up: page cache, lazy imports
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def write_nclt(root: Path, scans: int = 10, points: int = 70_000) -> None:
    rng = np.random.default_rng(0)
    stamps = 1_000_000 + 100_000 * np.arange(scans)
    for t in stamps:
        r = rng.uniform(1, 95, points)
        a = rng.uniform(-np.pi, np.pi, points)
        xyz = np.column_stack([r * np.cos(a), r * np.sin(a), rng.uniform(-3, 20, points)])
        path = root / "2012-01-22" / "velodyne_sync" / f"{t}.bin"
        write_velodyne_sync(path, xyz, rng.integers(0, 255, points), rng.integers(0, 32, points))
    gt_t = np.arange(stamps[0] - 100_000, stamps[-1] + 200_000, 10_000)
    gt = root / "ground_truth" / "groundtruth_2012-01-22.csv"
    write_groundtruth(gt, gt_t, np.tile(np.eye(4), (len(gt_t), 1, 1)))


def measure(label: str, session: Session, decode: Callable[[Path], object], repeats: int) -> str:
    paths = session.paths
    mb = sum(p.stat().st_size for p in paths) / 1e6
    n_points = np.mean([len(session[i].points) for i in range(len(session))])
    t_decode = best_of(repeats, lambda: [decode(p) for p in paths])
    t_session = best_of(repeats, lambda: [session[i] for i in range(len(session))])
    t_bytes = best_of(repeats, lambda: [p.read_bytes() for p in paths])
    n = len(paths)
    return (
        f"{label:<18} {n:>5} {mb:>7.1f} {n_points:>9.0f} {n / t_decode:>9.1f} {mb / t_decode:>8.0f}"
        f" {n / t_session:>9.1f} {mb / t_session:>8.0f} {mb / t_bytes:>8.0f} {t_session / t_bytes:>8.1f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="timed passes per row (best kept)")
    args = parser.parse_args()
    header = (
        f"{'format (data)':<18} {'scans':>5} {'MB':>7} {'pts/scan':>9} {'decode/s':>9}"
        f" {'MB/s':>8} {'session/s':>9} {'MB/s':>8} {'bytes':>8} {'x bytes':>8}"
    )
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        write_nclt(Path(tmp))
        session = open_session("nclt", tmp, "2012-01-22")
        rows.append(measure("nclt (synthetic)", session, read_velodyne_sync, args.repeats))
    kitti = SHARED / "kitti09_seq09_f3_f10-14"
    if kitti.is_dir():
        session = open_session("kitti", SHARED, kitti.name)
        rows.append(measure("kitti (seq 09)", session, read_bin, args.repeats))
    else:
        rows.append(f"kitti: skipped, {kitti} not found")
    balm = SHARED / "balm_realworld_subset"
    if balm.is_dir():
        session = open_session("pcd", balm, "scans")
        rows.append(measure("pcd (BALM)", session, read_cloud, args.repeats))
    else:
        rows.append(f"pcd: skipped, {balm} not found")
    print(f"reader throughput, best of {args.repeats} warm passes; MB = file bytes")
    print(header)
    print("-" * len(header))
    print("\n".join(rows))


if __name__ == "__main__":
    main()
