"""Realism of the synthetic world: its scans' statistics beside real scans of shared/data.

Usage: ``python benchmarks/bench_realism.py [--size small] [--seed 0] [--scans 25]
[--data DIR] [--shared ../shared/data]``

Rows: every season of the simulated world (``--scans`` scans per season spread over its
first traversal, simulated in memory exactly as ``mapdiag simulate`` writes them; or read from
an NCLT-layout root with ``--data``), the same world seen by a VLP-32C (Argoverse 1's
sensor, same mount), the real Argoverse 1 sweep (two VLP-32C) and the real KITTI HDL-64E
scans. Columns: points per scan, BEV occupancy in the seeds' band (0.5-1.5 m) at the ``cpu``
and ``wide`` presets, the range histogram; then the return rate per laser. The targets of
issue 9 are checked at the end: the simulated world's mean occupancy at ``cpu`` within 25 %
of the real 32-beam sweep's, and its points per scan within 25 % of a real HDL-32E's
(2170 firings x 32 lasers at 10 Hz times the return rate measured on the real 32-beam sweep).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from toolkit.image.stacks import level_points
from toolkit.sim import SEASONS, World, sim_config
from toolkit.sim.lidar import single_thread_blas
from toolkit.sim.realism import (
    HDL32E_FIRINGS,
    VLP32C_FIRINGS,
    Cloud,
    RealismStats,
    default_real_data,
    real_clouds,
    realism_stats,
    render_table,
    session_clouds,
)

#: Velodyne VLP-32C laser elevations [deg] (VLP-32C user manual), Argoverse 1's sensor.
VLP32C_DEG = (-25.0, -15.639, -11.31, -8.843, -7.254, -6.148, -5.333, -4.667, -4.0, -3.667,
              -3.333, -3.0, -2.667, -2.333, -2.0, -1.667, -1.333, -1.0, -0.667, -0.333, 0.0,
              0.333, 0.667, 1.0, 1.333, 1.667, 2.333, 3.333, 4.667, 7.0, 10.333, 15.0)  # fmt: skip


def world_rows(size: str, seed: int, scans: int, **overrides: object) -> list[RealismStats]:
    """One row per season of the world ``(size, seed)``, simulated in memory."""
    world = World(sim_config(size, **overrides), seed)
    sensor = "VLP-32C sim" if overrides else "HDL-32E sim"
    rows = []
    with single_thread_blas():
        for season in SEASONS:
            trip = world.traversals[season][0]
            picks = np.linspace(1, len(trip.stamps) - 2, scans).astype(int)
            clouds = []
            for i in picks:
                scan = world.scan(season, 0, int(i))
                points = level_points(scan.points(), trip.poses[i])
                clouds.append(Cloud(points, world.config.body_height_m, scan.laser))
            name = f"{size} seed {seed} {season}"
            rows.append(realism_stats(clouds, name, sensor, firings=world.lidar.firings))
    return rows


def data_rows(root: Path, every: int) -> list[RealismStats]:
    from toolkit.datasets import list_sessions

    return [
        realism_stats(
            session_clouds(root, s, every),
            f"{root.name} {s}",
            "NCLT layout",
            firings=HDL32E_FIRINGS,
        )
        for s in list_sessions("nclt", root)
    ]


def real_rows(shared: Path | None) -> list[RealismStats]:
    return [
        realism_stats(clouds, name, sensor, firings=firings)
        for name, sensor, firings, clouds in (real_clouds(shared) if shared else [])
    ]


def mean(rows: list[RealismStats], what: str) -> float:
    values = [r.occupancy["cpu"] if what == "occ" else r.points_per_scan for r in rows]
    return float(np.mean(values))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="small")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scans", type=int, default=25, help="scans per season")
    parser.add_argument("--data", type=Path, help="read an NCLT-layout root instead")
    parser.add_argument("--every", type=int, default=20, help="with --data: every k-th scan")
    parser.add_argument("--shared", type=Path, default=default_real_data())
    args = parser.parse_args()

    sim = (
        data_rows(args.data, args.every)
        if args.data
        else world_rows(args.size, args.seed, args.scans)
    )
    vlp = [] if args.data else world_rows(
        args.size, args.seed, max(args.scans // 2, 4), beams=32,
        beam_elevations_deg=VLP32C_DEG, azimuth_step_deg=360.0 / VLP32C_FIRINGS,
    )  # fmt: skip
    real = real_rows(args.shared)
    print(render_table([*sim, *vlp, *real]))
    if not real:
        print(f"(no real scans under {args.shared})")
        return
    argo = real[0]
    occ, pts = mean(sim, "occ"), mean(sim, "pts")
    rate = float(np.mean(argo.laser_rate)) if argo.laser_rate else float("nan")
    hdl = HDL32E_FIRINGS * 32 * rate
    print()
    print(f"simulated world, mean of {len(sim)} sessions: occupancy (cpu) {100 * occ:.2f}%, "
          f"{pts:,.0f} points per scan")  # fmt: skip
    lo, hi = 0.75 * argo.occupancy["cpu"], 1.25 * argo.occupancy["cpu"]
    ok = "met" if lo <= occ <= hi else "MISSED"
    print(f"target occupancy within 25% of {argo.name} {100 * argo.occupancy['cpu']:.2f}% "
          f"[{100 * lo:.2f}, {100 * hi:.2f}]%: {ok} (ratio {occ / argo.occupancy['cpu']:.2f})")  # fmt: skip
    ok = "met" if 0.75 * hdl <= pts <= 1.25 * hdl else "MISSED"
    print(f"target points within 25% of a real HDL-32E ({HDL32E_FIRINGS} x 32 rays x "
          f"{100 * rate:.1f}% returns = {hdl:,.0f}): {ok} (ratio {pts / hdl:.2f})")  # fmt: skip
    if vlp:
        v = mean(vlp, "occ")
        print(f"same world seen by one VLP-32C (Argoverse's sensor): occupancy {100 * v:.2f}% "
              f"(ratio {v / argo.occupancy['cpu']:.2f} to {argo.name}); the HDL-32E sees "
              f"{occ / v:.2f}x of it (5 of its lasers within 3 deg of level vs 18)")  # fmt: skip


if __name__ == "__main__":
    main()
