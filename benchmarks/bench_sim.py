"""Simulator speed: scans per second and wall time for the ``tiny`` and ``small`` worlds.

Usage: ``python benchmarks/bench_sim.py [--sizes tiny small] [--workers N] [--keep DIR]``

Prints one row per size: wall and CPU time (workers included) of ``toolkit.sim.simulate`` (world
build, truth, CSVs, scans, picture), scans written, scans per second, places, and the median
per-scan cost (wall and CPU time of ``World.simulate_scan`` over a sample of scans, one open3d
thread). The machines are shared: run it twice, read the medians, and trust CPU time over wall
time when the load average (printed) exceeds the core count.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from toolkit.sim import World, sim_config, simulate


def cpu_seconds() -> float:
    """User + system CPU of this process and its finished children (forked workers)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def per_scan_cost(size: str, samples: int = 40) -> tuple[float, float, int, float]:
    """Median wall / CPU ms of one simulated scan, rays per scan, median returns per scan."""
    world = World(sim_config(size), 0)
    world.threads = 1
    season = "2012-08-04"
    n = len(world.traversals[season][0].stamps)
    world.simulate_scan(season, 0, 0)  # builds the scene (BVH) outside the timing
    wall, cpu, points = [], [], []
    for i in np.linspace(1, n - 1, samples).astype(int):
        t, c = time.perf_counter(), time.process_time()
        p, _, _ = world.simulate_scan(season, 0, int(i))
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        points.append(len(p))
    ms = 1000.0
    return (
        ms * float(np.median(wall)),
        ms * float(np.median(cpu)),
        len(world.lidar),
        float(np.median(points)),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["tiny", "small"])
    parser.add_argument("--workers", type=int, default=None, help="default: simulate's choice")
    parser.add_argument("--keep", type=Path, default=None, help="write worlds here and keep them")
    args = parser.parse_args()
    rows = []
    for size in args.sizes:
        scan_wall, scan_cpu, rays, points = per_scan_cost(size)
        base = args.keep or Path(tempfile.mkdtemp(prefix="bench_sim_"))
        out = base / size
        try:
            t, c = time.perf_counter(), cpu_seconds()
            summary = simulate(out, size, 0, progress=False, overwrite=True, workers=args.workers)
            wall, cpu = time.perf_counter() - t, cpu_seconds() - c
        finally:
            if args.keep is None:
                shutil.rmtree(base, ignore_errors=True)
        scans = sum(summary.scans.values())
        rows.append(
            (
                size,
                wall,
                cpu,
                scans,
                scans / wall,
                summary.places,
                rays,
                points,
                scan_wall,
                scan_cpu,
            )
        )
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(
        f"{'size':6s} {'wall s':>7s} {'cpu s':>6s} {'scans':>6s} {'scans/s':>8s} {'places':>6s}"
        f" {'rays':>6s} {'points':>7s} {'scan ms':>8s} {'scan cpu ms':>11s}"
    )
    for size, wall, cpu, scans, rate, places, rays, points, sw, sc in rows:
        print(
            f"{size:6s} {wall:7.1f} {cpu:6.1f} {scans:6d} {rate:8.1f} {places:6d} {rays:6d}"
            f" {points:7.0f} {sw:8.2f} {sc:11.2f}"
        )


if __name__ == "__main__":
    main()
