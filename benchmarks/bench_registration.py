"""The registration peer: kiss-icp beside the project's ICP, on the same pairs, side by side.

Both methods run through :func:`toolkit.truth.registration.register` (``method`` icp or
kiss-icp), with the two configurations mapdiag registers with:

- ``refine``: the coarse-to-fine step (``mapdiag localize`` refines a retrieved pose:
  ICP over 2 / 1 / 0.5 / 0.25 m voxels, no global step; diagnosis.localizer.localization);
- ``truth``: the registration-based change truth (``TRUTH_REGISTRATION``: 1 / 0.5 / 0.25 m,
  FPFH + RANSAC when the fitness from the prior is below 0.3).

The fitness / RMSE check is the same for both (so is the acceptance); only the local step
differs. Pairs (source -> target, truth ``T_target_source``):

- ``kitti09``: real HDL-64E scans, KITTI 09 frames 3 and 10-14, every pair of them (15; 0.4
  to 4.5 m apart), KITTI's ground-truth poses (accurate to a few cm: an error floor);
- ``balm``: real BALM scans 40-51 (11 consecutive pairs, 2 Hz) and the revisit pairs
  112/174, 113/175, 114/176 (2.3 m, 85-100 deg apart); BALM's input poses are odometry grade,
  so errors against them are errors against odometry (a floor of a few cm);
- ``synthetic``: the simulated tiny world of ``--seed``: live scans of the three later seasons
  against the nearest map-season scan (within 3 m), the simulator's exact poses; the seasons'
  changes are in the pairs, as in the change truth.

Each pair is started from its truth composed with a seeded perturbation at three levels
(``near`` 0.5 m / 2 deg, ``gps`` 1.5 m / 5 deg, ``far`` 3 m / 10 deg; horizontal translation,
yaw), one draw per level. A trial fails when it ends more than 0.5 m or 2 deg off the truth.
Every median, p90, failure rate and the time ratio carries a paired-bootstrap 95% interval
over the trials (toolkit.score.bootstrap.paired_bootstrap); times are wall seconds per pair
of one ``register`` call (downsampling, the local step, the global step if it runs, the
check), measured one after the other in this process (kiss-icp with 1 thread, its
deterministic setting; open3d with OMP_NUM_THREADS).

Run: ``OMP_NUM_THREADS=2 .venv/bin/python benchmarks/bench_registration.py --seed 0
[--world DIR] [--json OUT]``; a missing ``../shared/data`` folder is reported and skipped.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from toolkit.core.geometry import invert, pose_error, pose_from_xyz_rpy
from toolkit.datasets import open_session
from toolkit.score.bootstrap import Interval, paired_bootstrap
from toolkit.truth.groundtruth import TRUTH_REGISTRATION
from toolkit.truth.registration import LOCAL_METHODS, RegistrationConfig, register

SHARED = Path(
    os.environ.get("MAPDIAG_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
)
CONFIGS = {
    "refine": RegistrationConfig(global_fallback=False, voxel_sizes_m=(2.0, 1.0, 0.5, 0.25)),
    "truth": TRUTH_REGISTRATION,
}
LEVELS = {"near": (0.5, 2.0), "gps": (1.5, 5.0), "far": (3.0, 10.0)}  # metres, degrees
FAIL_M, FAIL_DEG = 0.5, 2.0
SEASONS = ("2012-01-22", "2012-03-31", "2012-08-04", "2012-11-17")  # map season first


@dataclass(frozen=True)
class Pair:
    """Two clouds ``[N, 3]`` and the true ``T_target_source``."""

    group: str
    name: str
    source: np.ndarray
    target: np.ndarray
    truth: np.ndarray


def _xyz(points: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(points[:, :3], dtype=np.float64)


def kitti_pairs(shared: Path) -> list[Pair] | str:
    folder = shared / "kitti09_seq09_f3_f10-14"
    if not folder.is_dir():
        return f"kitti09: skipped, {folder} not found"
    session = open_session("kitti", shared, folder.name)
    scans = [session[i] for i in range(len(session))]
    names = [p.stem for p in session.paths]
    return [
        Pair("kitti09", f"{names[j]}->{names[i]}", _xyz(scans[j].points), _xyz(scans[i].points),
             invert(scans[i].pose) @ scans[j].pose)
        for i in range(len(scans))
        for j in range(i + 1, len(scans))
    ]  # fmt: skip


def balm_pairs(shared: Path) -> list[Pair] | str:
    folder = shared / "balm_realworld_subset"
    if not folder.is_dir():
        return f"balm: skipped, {folder} not found"
    session = open_session("pcd", folder, "scans")
    index = {p.stem: k for k, p in enumerate(session.paths)}
    chain = [(f"full{n}", f"full{n + 1}") for n in range(40, 51)]
    revisit = [("full112", "full174"), ("full113", "full175"), ("full114", "full176")]
    out = []
    for src, tgt in chain + revisit:
        s, t = session[index[src]], session[index[tgt]]
        out.append(Pair("balm", f"{src}->{tgt}", _xyz(s.points), _xyz(t.points),
                        invert(t.pose) @ s.pose))  # fmt: skip
    return out


def synthetic_pairs(world: Path, per_season: int) -> list[Pair]:
    from toolkit.sim import load_true_poses

    map_session = open_session("nclt", world, SEASONS[0])
    _, map_true = load_true_poses(world, SEASONS[0])
    map_xy = map_true[:, :2, 3]
    out = []
    for season in SEASONS[1:]:
        live = open_session("nclt", world, season)
        utime, true = load_true_poses(world, season)
        picks = np.linspace(0, len(live) - 1, per_season).astype(int)
        for k in picks:
            scan = live[int(k)]
            T_live = true[np.searchsorted(utime, scan.stamp)]
            d = np.linalg.norm(map_xy - T_live[:2, 3], axis=1)
            m = int(np.argmin(d))
            if d[m] > 3.0:
                continue
            ref = map_session[m]
            out.append(Pair("synthetic", f"{season}#{k}->{SEASONS[0]}#{m}", _xyz(scan.points),
                            _xyz(ref.points), invert(map_true[m]) @ T_live))  # fmt: skip
    return out


def perturbation(rng: np.random.Generator, metres: float, degrees: float) -> np.ndarray:
    """A rigid offset of exactly ``metres`` (horizontal, random direction) and ``degrees`` of
    yaw (random sign)."""
    angle = rng.uniform(0, 2 * np.pi)
    yaw = np.radians(degrees) * rng.choice([-1.0, 1.0])
    return pose_from_xyz_rpy(metres * np.cos(angle), metres * np.sin(angle), 0.0, 0.0, 0.0, yaw)


def trials(pairs: list[Pair], seed: int) -> Iterator[dict[str, object]]:
    """One row per (pair, level, config, method): errors, time, acceptance."""
    rng = np.random.default_rng(seed)
    for pair in pairs:
        for level, (metres, degrees) in LEVELS.items():
            init = pair.truth @ perturbation(rng, metres, degrees)
            for config_name, base in CONFIGS.items():
                for method in LOCAL_METHODS:
                    config = replace(base, method=method)
                    t0 = time.perf_counter()
                    result = register(pair.source, pair.target, init, config)
                    seconds = time.perf_counter() - t0
                    dt, dr = pose_error(result.transform, pair.truth)
                    yield {
                        "group": pair.group, "pair": pair.name, "level": level,
                        "config": config_name, "method": method, "t_err_m": float(dt),
                        "r_err_deg": float(np.degrees(dr)), "seconds": seconds,
                        "accepted": result.accepted, "fitness": result.fitness,
                        "steps": result.method, "transform": result.transform.tolist(),
                    }  # fmt: skip


def _interval(stat: Callable[[np.ndarray], float], n: int) -> Interval:
    return paired_bootstrap(stat, n, resamples=1000, seed=0)


def _fmt(i: Interval, digits: int = 3) -> str:
    return f"{i.value:.{digits}f} [{i.low:.{digits}f}, {i.high:.{digits}f}]"


def summarise(rows: list[dict[str, object]]) -> tuple[list[str], dict[str, object]]:
    """Table lines and the JSON summary per (group, config): each method's errors, failures and
    time, and the time ratio kiss-icp / icp over the same trials."""
    lines, summary = [], {}
    header = (
        f"{'pairs':<10} {'config':<7} {'method':<9} {'n':>4} {'median t [m]':>22} "
        f"{'p90 t [m]':>22} {'median r [deg]':>22} {'p90 r [deg]':>22} "
        f"{'failed':>20} {'accepted':>8} {'s/pair':>7}"
    )
    lines += [header, "-" * len(header)]
    keys = sorted({(str(r["group"]), str(r["config"])) for r in rows}, key=lambda k: k)
    for group, config in keys:
        by = {
            m: [r for r in rows if (r["group"], r["config"], r["method"]) == (group, config, m)]
            for m in LOCAL_METHODS
        }
        entry: dict[str, object] = {}
        for method, sel in by.items():
            t = np.array([r["t_err_m"] for r in sel], dtype=float)
            rot = np.array([r["r_err_deg"] for r in sel], dtype=float)
            failed = (t > FAIL_M) | (rot > FAIL_DEG)
            seconds = np.array([r["seconds"] for r in sel], dtype=float)
            n = len(sel)
            stats = {
                "median_t_m": _interval(lambda i, t=t: float(np.median(t[i])), n),
                "p90_t_m": _interval(lambda i, t=t: float(np.quantile(t[i], 0.9)), n),
                "median_r_deg": _interval(lambda i, r=rot: float(np.median(r[i])), n),
                "p90_r_deg": _interval(lambda i, r=rot: float(np.quantile(r[i], 0.9)), n),
                "failure_rate": _interval(lambda i, f=failed: float(f[i].mean()), n),
            }
            accepted = float(np.mean([bool(r["accepted"]) for r in sel]))
            entry[method] = {
                "n": n, "accepted": accepted, "mean_seconds": float(seconds.mean()),
                **{k: v.to_dict() for k, v in stats.items()},
            }  # fmt: skip
            lines.append(
                f"{group:<10} {config:<7} {method:<9} {n:>4} {_fmt(stats['median_t_m']):>22} "
                f"{_fmt(stats['p90_t_m']):>22} {_fmt(stats['median_r_deg']):>22} "
                f"{_fmt(stats['p90_r_deg']):>22} {_fmt(stats['failure_rate'], 2):>20} "
                f"{accepted:>8.2f} {seconds.mean():>7.2f}"
            )
        icp_s = np.array([r["seconds"] for r in by["icp"]], dtype=float)
        kiss_s = np.array([r["seconds"] for r in by["kiss-icp"]], dtype=float)
        ratio = _interval(lambda i, a=kiss_s, b=icp_s: float(a[i].mean() / b[i].mean()), len(icp_s))
        gap = [  # where the two end apart: the truth's own error does not enter
            float(pose_error(np.asarray(a["transform"]), np.asarray(b["transform"]))[0])
            for a, b in zip(by["icp"], by["kiss-icp"])
        ]
        t_icp = np.array([r["t_err_m"] for r in by["icp"]], dtype=float)
        t_kiss = np.array([r["t_err_m"] for r in by["kiss-icp"]], dtype=float)
        error_ratio = _interval(
            lambda i, a=t_kiss, b=t_icp: float(np.median(a[i]) / np.median(b[i])), len(t_icp)
        )
        entry["time_ratio_kiss_over_icp"] = ratio.to_dict()
        entry["median_t_err_ratio_kiss_over_icp"] = error_ratio.to_dict()
        entry["median_icp_to_kiss_m"] = float(np.median(gap))
        lines.append(
            f"{'':<10} {config:<7} time kiss-icp / icp: {_fmt(ratio, 2)}; median translation "
            f"error kiss-icp / icp: {_fmt(error_ratio, 2)}; the two end "
            f"{np.median(gap):.3f} m apart (median)"
        )
        summary[f"{group}/{config}"] = entry
    return lines, summary


def truth_agreement(world: Path, every: int) -> list[str]:
    """The registration truth (``mapdiag score --truth data``) made with each method against
    the simulator's exact truth, map season -> each later season, every ``every``-th live
    image: pooled cell precision / recall / F1 (toolkit.score.metrics.agreement), and the F1
    difference kiss-icp - icp over the images both accept, with its paired interval."""
    from diagnosis.score.scoring import truths_for
    from toolkit.image.preprocess import preprocess
    from toolkit.score.metrics import agreement
    from toolkit.truth.groundtruth import GroundTruthConfig

    stacks = preprocess(world, progress=False)
    lines = ["registration truth vs exact truth (cells pooled over accepted images):"]
    for live in SEASONS[1:]:
        ids = np.arange(0, len(stacks.stacks[live]), every)
        exact = truths_for(stacks, SEASONS[0], live, ids, "exact", progress=False)
        counts = {}
        for method in LOCAL_METHODS:
            config = GroundTruthConfig(registration=replace(TRUTH_REGISTRATION, method=method))
            t0 = time.perf_counter()
            data = truths_for(stacks, SEASONS[0], live, ids, "data", config, progress=False)
            seconds = (time.perf_counter() - t0) / len(ids)
            a = agreement(data, exact)
            lines.append(
                f"  {SEASONS[0]} -> {live} {method:<8} images {a['images']:.0f} "
                f"(rejected {a['images_rejected']:.0f}) precision {a['precision']:.3f} recall "
                f"{a['recall']:.3f} F1 {a['f1']:.3f} (chance {a['chance_f1']:.3f}) "
                f"{seconds:.2f} s/image"
            )
            counts[method] = np.array(
                [
                    (
                        (d.changed & e.changed).sum(),
                        (d.changed != e.changed).sum(),
                        d.accepted,
                    )
                    for d, e in zip(data, exact)
                ],
                dtype=float,
            )
        both = (counts["icp"][:, 2] > 0) & (counts["kiss-icp"][:, 2] > 0)
        icp, kiss = counts["icp"][both], counts["kiss-icp"][both]

        def f1_gap(i: np.ndarray, a: np.ndarray = kiss, b: np.ndarray = icp) -> float:
            def f1(c: np.ndarray) -> float:
                tp, wrong = c[i, 0].sum(), c[i, 1].sum()
                return float(2 * tp / (2 * tp + wrong)) if tp + wrong else float("nan")

            return f1(a) - f1(b)

        gap = _interval(f1_gap, int(both.sum()))
        lines.append(f"  {'':<10} F1 kiss-icp - icp on {both.sum()} images: {_fmt(gap)}")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="synthetic world seed, perturbations")
    parser.add_argument("--world", type=Path, help="a simulated world (default: simulate tiny)")
    parser.add_argument("--per-season", type=int, default=8, help="synthetic pairs per season")
    parser.add_argument("--skip-real", action="store_true", help="only the synthetic pairs")
    parser.add_argument("--json", type=Path, help="write every trial and the summary here")
    parser.add_argument(
        "--truth-every", type=int, default=0,
        help="also compare the registration truths of both methods with the exact truth on the "
        "world, every k-th live image (0: no; needs --world, preprocessed there)",
    )  # fmt: skip
    args = parser.parse_args()
    if args.truth_every:
        if args.world is None:
            parser.error("--truth-every needs --world (a simulated world it may preprocess)")
        print("\n".join(truth_agreement(args.world, args.truth_every)))
        return

    notes: list[str] = []
    pairs: list[Pair] = []
    for found in [] if args.skip_real else [kitti_pairs(SHARED), balm_pairs(SHARED)]:
        if isinstance(found, str):
            notes.append(found)
        else:
            pairs += found
    with tempfile.TemporaryDirectory() as tmp:
        world = args.world
        if world is None:
            from toolkit.sim import simulate

            world = Path(tmp) / "world"
            simulate(world, "tiny", seed=args.seed, progress=False)
        pairs += synthetic_pairs(world, args.per_season)
    t0 = time.perf_counter()
    rows = list(trials(pairs, args.seed))
    lines, summary = summarise(rows)
    groups = {g: sum(p.group == g for p in pairs) for g in ("kitti09", "balm", "synthetic")}
    print(
        f"registration: kiss-icp beside ICP, seed {args.seed}; pairs {groups}, levels "
        f"{LEVELS} (m, deg), failure > {FAIL_M} m or > {FAIL_DEG} deg; "
        f"{time.perf_counter() - t0:.0f} s"
    )
    print("\n".join(notes + lines))
    if args.json:
        args.json.write_text(json.dumps({"summary": summary, "trials": rows}, indent=1))


if __name__ == "__main__":
    main()
