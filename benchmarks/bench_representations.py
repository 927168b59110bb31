"""Representations: MNTH BEV and Scan Context vs a per-point Python loop and vs one pass.

For each scan, side by side in one run: ``toolkit.image.bev.mnth_image`` (``cpu`` and ``wide``
presets) and ``toolkit.image.scancontext.scan_context`` (C++ defaults), each against

* two per-point Python loops in the style of the public Scan Context Python code (PyICP-SLAM's
  ``ptcloud2sc``): one follows the definition exactly (numpy float32 scalars where it rounds to
  float32, like PyICP-SLAM's per-point numpy calls) and its output is checked equal to ours
  bit for bit (``exact``); the other uses plain Python floats from ``tolist()`` and ``math``
  (float64, not bit-exact, 1.5-3x faster). ``x loop`` is the first loop's time over ours (the
  target, >= 200x); ``x py`` the second's (CPU time), for a stricter view.
* ``floor``: ``np.max(points)``, one contiguous pass over the ``[N, 4]`` array (the memory
  floor; ``points.max(axis=0)`` is ~50x slower and is not the floor). Targets: BEV <= 10x,
  Scan Context <= 30x, on the ~127k-point KITTI scans (the simulated scan is listed for scale).

Scans: the real KITTI sequence-09 HDL-64E scans from ``<project>/../shared/data`` (or
``$MAPDIAG_SHARED_DATA``), height offset 1.73 m (KITTI devkit sensor height), and one scan of
the ``small`` synthetic world (``toolkit.sim``, HDL-32E; height offset = its body height); if
the simulator cannot build it, a KITTI scan subsampled to 60k points stands in, labelled so.

Timing: ``--rounds`` rounds; in each, every function runs ``--inner`` times in a row on the same
array (so each sees its own warm cache); the median over all calls is reported, both as wall
time (``time.perf_counter``) and as the CPU time of the benchmark thread (``time.thread_time``).
Functions alternate within a round, so machine noise hits them alike; but on a shared machine a
2 ms call is preempted far more often than a 0.07 ms one, which inflates the wall ratios, and
the CPU-time columns are what the call costs on its own. ``faults`` is minor page faults per
call (memory the allocator had to fetch fresh from the kernel).

Run: ``.venv/bin/python benchmarks/bench_representations.py [--rounds 15 --inner 10]``
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from toolkit.image.bev import BEVConfig, mnth_image, preset
from toolkit.image.scancontext import ScanContextConfig, scan_context

SHARED = Path(
    os.environ.get("MAPDIAG_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
)
KITTI_HEIGHT_M = 1.73  # KITTI odometry devkit: HDL-64E ~1.73 m above the road
F32 = np.float32


def loop_bev(points: np.ndarray, config: BEVConfig) -> np.ndarray:
    """Per-point MNTH, exactly the module definition (float32 scalar arithmetic)."""
    size = config.size
    image = np.zeros((size, size), dtype=np.float32)
    off, lo, hi = F32(config.height_offset_m), F32(config.z_min_m), F32(config.z_max_m)
    res, half, rng = (
        F32(config.resolution_m),
        F32(size / 2),
        F32(config.z_max_m) - F32(config.z_min_m),
    )
    for x, y, z in points[:, :3]:
        h = z + off
        if lo <= h <= hi:
            u, w = half - x / res, half - y / res
            if 0 <= u < size and 0 <= w < size:
                i, j = math.floor(u), math.floor(w)
                v = (h - lo) / rng
                if v > image[i, j]:
                    image[i, j] = v
    return image


def loop_scan_context(points: np.ndarray, config: ScanContextConfig) -> np.ndarray:
    """Per-point Scan Context (module definition, C++ ceil bins)."""
    rings, sectors = config.rings, config.sectors
    k_r, max_r, off = (
        F32(rings / config.max_range_m),
        F32(config.max_range_m),
        F32(config.height_offset_m),
    )
    top = [[-math.inf] * sectors for _ in range(rings)]
    two_pi = 2 * math.pi
    for x, y, z in points[:, :3]:
        r = np.sqrt(x * x + y * y)
        if r > max_r:
            continue
        theta = math.atan2(float(y), float(x))
        if theta < 0:
            theta += two_pi
        i = max(min(rings, math.ceil(r * k_r)), 1) - 1
        j = max(min(sectors, math.ceil(theta / two_pi * sectors)), 1) - 1
        h = z + off
        if h > top[i][j]:
            top[i][j] = h
    desc = np.array(top, dtype=np.float32)
    desc[desc == -np.inf] = 0.0
    return desc


def py_loop_bev(points: np.ndarray, config: BEVConfig) -> np.ndarray:
    """Per-point MNTH in plain Python floats (float64): the fastest loop, not bit-exact."""
    size = config.size
    image = [[0.0] * size for _ in range(size)]
    off, lo, hi, res = config.height_offset_m, config.z_min_m, config.z_max_m, config.resolution_m
    half, span = size / 2, config.z_max_m - config.z_min_m
    for x, y, z in points[:, :3].tolist():
        h = z + off
        if lo <= h <= hi:
            u, w = half - x / res, half - y / res
            if 0 <= u < size and 0 <= w < size:
                row = image[math.floor(u)]
                j = math.floor(w)
                v = (h - lo) / span
                if v > row[j]:
                    row[j] = v
    return np.array(image, dtype=np.float32)


def py_loop_scan_context(points: np.ndarray, config: ScanContextConfig) -> np.ndarray:
    """Per-point Scan Context in plain Python floats (float64): fastest loop, not bit-exact."""
    rings, sectors = config.rings, config.sectors
    k_r, max_r, off = rings / config.max_range_m, config.max_range_m, config.height_offset_m
    top = [[-math.inf] * sectors for _ in range(rings)]
    two_pi = 2 * math.pi
    for x, y, z in points[:, :3].tolist():
        r = math.sqrt(x * x + y * y)
        if r > max_r:
            continue
        theta = math.atan2(y, x)
        if theta < 0:
            theta += two_pi
        row = top[max(min(rings, math.ceil(r * k_r)), 1) - 1]
        j = max(min(sectors, math.ceil(theta / two_pi * sectors)), 1) - 1
        if z + off > row[j]:
            row[j] = z + off
    desc = np.array(top, dtype=np.float32)
    desc[desc == -np.inf] = 0.0
    return desc


@dataclass
class Case:
    label: str
    points: np.ndarray
    kitti: bool  # the targets apply to the real ~127k-point KITTI scans
    bev_offset_m: float


@dataclass
class Rep:
    kind: str  # "BEV" or "Scan Context": which target applies
    label: str
    ours: Callable[[], np.ndarray]
    loop: Callable[[], np.ndarray]
    py_loop: Callable[[], np.ndarray]


TARGETS = {"BEV": 10.0, "Scan Context": 30.0}  # x the floor, from the task brief


def representations(case: Case) -> list[Rep]:
    """Our functions and their loops, bound to one scan."""
    pts = case.points
    reps = []
    for name in ("cpu", "wide"):
        bev = preset(name, height_offset_m=case.bev_offset_m)
        reps.append(
            Rep(
                "BEV",
                f"BEV {name} {bev.size}px/{bev.resolution_m}m",
                partial(mnth_image, pts, bev),
                partial(loop_bev, pts, bev),
                partial(py_loop_bev, pts, bev),
            )
        )
    sc = ScanContextConfig()
    reps.append(
        Rep(
            "Scan Context",
            f"Scan Context {sc.rings}x{sc.sectors}",
            partial(scan_context, pts, sc),
            partial(loop_scan_context, pts, sc),
            partial(py_loop_scan_context, pts, sc),
        )
    )
    return reps


def load_cases() -> list[Case]:
    cases = []
    velodyne = SHARED / "kitti09_seq09_f3_f10-14" / "velodyne"
    paths = sorted(velodyne.glob("*.bin")) if velodyne.is_dir() else []
    if not paths:
        print(f"KITTI scans not found under {velodyne}: skipped")
    for path in paths:
        pts = np.fromfile(path, dtype="<f4").reshape(-1, 4)
        cases.append(Case(f"KITTI 09/{path.stem}", pts, True, KITTI_HEIGHT_M))
    try:
        from toolkit.sim import World, sim_config

        world = World(sim_config("small"), 0)
        season = next(iter(world.traversals))
        pts = world.simulate_scan(season, 0, 10)[0]
        cases.append(Case("sim HDL-32E small/10", pts, False, world.config.body_height_m))
    except Exception as exc:  # the simulator is another module: report, use the stand-in
        print(f"toolkit.sim unavailable ({type(exc).__name__}: {exc}); using a KITTI stand-in")
        if paths:
            pts = np.fromfile(paths[0], dtype="<f4").reshape(-1, 4)
            sub = pts[:: len(pts) // 60_000][:60_000].copy()
            cases.append(Case("stand-in: KITTI sub60k", sub, False, KITTI_HEIGHT_M))
    return cases


@dataclass
class Timing:
    wall: float  # median seconds per call, time.perf_counter
    cpu: float  # median seconds per call, time.thread_time (CPU time of this thread)
    faults: float  # minor page faults per call


def median_times(
    fns: dict[str, Callable[[], object]], rounds: int, inner: int
) -> dict[str, Timing]:
    """Median wall and CPU seconds and page faults per call, for each function."""
    for fn in fns.values():
        for _ in range(3):
            fn()  # warm-up: caches, lazy imports, the allocator's thresholds
    wall: dict[str, list[float]] = {k: [] for k in fns}
    cpu: dict[str, list[float]] = {k: [] for k in fns}
    faults = dict.fromkeys(fns, 0)
    for _ in range(rounds):
        for name, fn in fns.items():
            f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            for _ in range(inner):
                c0 = time.thread_time()
                t0 = time.perf_counter()
                fn()
                t1 = time.perf_counter()
                cpu[name].append(time.thread_time() - c0)
                wall[name].append(t1 - t0)
            faults[name] += resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
    return {
        k: Timing(
            statistics.median(wall[k]), statistics.median(cpu[k]), faults[k] / (rounds * inner)
        )
        for k in fns
    }


def time_loop(fn: Callable[[], np.ndarray], repeats: int) -> tuple[float, float, np.ndarray]:
    """Median wall and CPU seconds of ``repeats`` runs of a per-point loop, and its output."""
    wall, cpu, out = [], [], np.empty(0)
    for _ in range(repeats):
        c0, t0 = time.thread_time(), time.perf_counter()
        out = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
    return statistics.median(wall), statistics.median(cpu), out


def verdict(vs_loop: float, vs_floor: float, target: float) -> str:
    return "PASS" if vs_loop >= 200 and vs_floor <= target else "FAIL"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=15, help="alternating rounds per scan")
    parser.add_argument("--inner", type=int, default=10, help="consecutive calls per round")
    parser.add_argument("--loop-repeats", type=int, default=2, help="per-point loop runs (median)")
    args = parser.parse_args()

    cases = load_cases()
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"{os.cpu_count()} CPUs, load average {load}")
    head = (
        f"{'scan':<22} {'points':>7} {'representation':<24} {'ours ms':>8} {'cpu ms':>7} "
        f"{'loop ms':>8} {'x loop':>6} {'x py':>5} {'floor ms':>8} {'cpu ms':>7} {'/floor':>6} "
        f"{'cpu':>5} {'target':>6} {'wall':>4} {'cpu':>4} {'faults':>6} {'exact':>5}"
    )
    print(head)
    print("-" * len(head))
    summary: dict[str, list[tuple[float, ...]]] = {}
    for case in cases:
        reps = representations(case)
        fns: dict[str, Callable[[], object]] = {"floor": partial(np.max, case.points)}
        fns.update({rep.label: rep.ours for rep in reps})
        timed = median_times(fns, args.rounds, args.inner)
        floor = timed["floor"]
        for rep in reps:
            f32_wall, f32_cpu, ref = time_loop(rep.loop, args.loop_repeats)
            _, py_cpu, _ = time_loop(rep.py_loop, args.loop_repeats)
            exact = np.array_equal(rep.ours(), ref)
            ours = timed[rep.label]
            target = TARGETS[rep.kind]
            ratios = (
                f32_wall / ours.wall,
                ours.wall / floor.wall,
                f32_cpu / ours.cpu,
                ours.cpu / floor.cpu,
                py_cpu / ours.cpu,
            )
            wall_ok = verdict(ratios[0], ratios[1], target) if case.kitti else "info"
            cpu_ok = verdict(ratios[2], ratios[3], target) if case.kitti else "info"
            print(
                f"{case.label:<22} {len(case.points):>7} {rep.label:<24} {ours.wall * 1e3:>8.3f} "
                f"{ours.cpu * 1e3:>7.3f} {f32_wall * 1e3:>8.1f} {ratios[0]:>6.0f} {ratios[4]:>5.0f} "
                f"{floor.wall * 1e3:>8.3f} {floor.cpu * 1e3:>7.3f} {ratios[1]:>6.1f} "
                f"{ratios[3]:>5.1f} {target:>6.0f} {wall_ok:>4} {cpu_ok:>4} {ours.faults:>6.1f} "
                f"{'yes' if exact else 'NO':>5}",
                flush=True,
            )
            if case.kitti:
                summary.setdefault(rep.label, []).append(ratios)
    print()
    print(
        "KITTI scans, median over scans; targets: >= 200x the exact per-point loop, BEV <= 10x and"
    )
    print("Scan Context <= 30x the floor. wall = perf_counter medians; cpu = thread_time medians")
    print("(CPU time of the benchmark thread: what the call costs when the machine is shared).")
    for label, rows in summary.items():
        med = [statistics.median(r[i] for r in rows) for i in range(5)]
        target = TARGETS["BEV" if label.startswith("BEV") else "Scan Context"]
        print(
            f"  {label:<24} wall: x loop {med[0]:>5.0f}, / floor {med[1]:>5.1f} "
            f"{verdict(med[0], med[1], target)}   cpu: x loop {med[2]:>5.0f}, "
            f"/ floor {med[3]:>5.1f} {verdict(med[2], med[3], target)}   "
            f"(cpu x plain-float loop {med[4]:.0f})"
        )


if __name__ == "__main__":
    main()
