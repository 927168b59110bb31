"""The simulation pipeline: world -> truth -> ground truth CSVs -> scans -> picture -> summary.

``simulate(out, size, seed)`` writes real NCLT layout under ``out`` (read it back with
``toolkit.datasets.open_session("nclt", out, date)``) plus the exact truth under ``out/sim``.
``out`` is a run folder (:mod:`toolkit.core.runfolder`, kind "simulated world"): the work is skipped
when it already holds a complete world of the same configuration (``sim/complete.json`` is
written last, then the manifest), and nothing but the simulator's own outputs is ever removed.
A folder of data the simulator did not write is refused, even with ``overwrite``.
"""

from __future__ import annotations

import logging
import multiprocessing
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from toolkit.core.config import from_dict, to_dict
from toolkit.core.errors import ConfigError, DatasetError
from toolkit.core.io import read_json, write_bytes, write_json
from toolkit.core.parallel import auto_workers, can_fork
from toolkit.core.runfolder import MANIFEST, Overwrite, fingerprint, key_difference, open_run
from toolkit.datasets.nclt import (
    object_ids_path,
    write_groundtruth,
    write_velodyne_sync,
    zup_to_ned,
)
from toolkit.sim.config import MAP_SEASON, SEASONS, SimConfig, sim_config
from toolkit.sim.lidar import single_thread_blas
from toolkit.sim.objects import DYNAMIC_ID_MIN
from toolkit.sim.render import render_world
from toolkit.sim.summary import BAND_M, BEV_CELL_M, BEV_HALF_M, SimSummary, summarise
from toolkit.sim.truth import sim_dir, write_truth
from toolkit.sim.world import ScanReturns, World

log = logging.getLogger(__name__)

COMPLETE = "complete.json"
SIM_KIND = "simulated world"
#: Bumped whenever the same (size, seed, config) would produce different files, so that a
#: world written by an older simulator is not mistaken for a complete one.
SIM_VERSION = 3
#: Scans per work item (progress granularity; results never depend on it).
CHUNK = 48


def run_key(size: str, seed: int, config: SimConfig) -> dict[str, Any]:
    """The resolved run configuration written to ``sim/config.json``."""
    return {"version": SIM_VERSION, "size": size, "seed": int(seed), "config": to_dict(config)}


def _outputs(out: Path) -> Iterator[Path]:
    """Every path the simulator writes (and may remove before rewriting)."""
    yield sim_dir(out)
    for s in SEASONS:
        yield out / s / "velodyne_sync"
        yield out / s / "sim_object_ids"
        yield out / "ground_truth" / f"groundtruth_{s}.csv"


def _clear(out: Path) -> None:
    for p in _outputs(out):
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()


def load_world(out: Path | str) -> World:
    """Rebuild the :class:`World` written under ``out`` from ``out/sim/config.json``.

    Raises:
        DatasetError: no simulated world there, or the rebuilt world differs from the one
            written (the simulator's code changed since).
    """
    out = Path(out)
    path = sim_dir(out) / "config.json"
    if not path.exists():
        raise DatasetError(f"{path}: not found (is {out} a simulated world?)")
    run = read_json(path)
    world = World(from_dict(SimConfig, run["config"]), int(run["seed"]))
    written = read_json(sim_dir(out) / "world.json").get("digest")
    if written != world.digest():
        raise DatasetError(
            f"{sim_dir(out) / 'world.json'}: the world rebuilt from config.json differs from the "
            "one written (simulator version changed?); simulate it again with overwrite"
        )
    return world


def write_groundtruth_csvs(out: Path, world: World) -> None:
    """``ground_truth/groundtruth_<date>.csv`` per session: the noisy rows of all traversals,
    North-East-Down (``zup_to_ned``), at ``groundtruth_rate_hz``."""
    for season, trips in world.traversals.items():
        stamps = np.concatenate([t.gt_stamps for t in trips])
        poses = zup_to_ned(np.concatenate([t.gt_poses for t in trips]))
        write_groundtruth(out / "ground_truth" / f"groundtruth_{season}.csv", stamps, poses)


# --------------------------------------------------------------------------- scans
_WORKER: dict[str, Any] = {}


def _init_worker() -> None:
    """Per forked process: the inherited world, one ray-casting thread per core."""
    _WORKER["world"].threads = 1


def _worker_chunk(task: tuple[str, int, int, int]) -> tuple[tuple[str, int, int, int], np.ndarray]:
    return task, scan_chunk(_WORKER["world"], _WORKER["out"], *task)


def band_cells(scan: ScanReturns, body_height_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Which returns of ``scan`` are in the MNTH band inside the 76.8 m window (bool ``[N]``),
    and the flat index of the 0.3 m cell of each of those (int64 ``[M]``).

    Cells are floored and bound-checked: a float32 point just inside the window's edge can
    round onto cell ``side`` (``--azimuth-step-deg 0.16`` once died of it: IndexError).
    """
    lo, hi = BAND_M
    side = round(2 * BEV_HALF_M / BEV_CELL_M)
    height = scan.height(body_height_m)
    band = np.flatnonzero((height >= lo) & (height <= hi))
    T = scan.T_sensor_velodyne
    xy = np.take(scan.xyz_velodyne, band, axis=0) @ T[:2, :3].T.astype(np.float32)
    cells = np.floor((xy + (T[:2, 3] + BEV_HALF_M).astype(np.float32)) / np.float32(BEV_CELL_M))
    inside = (cells >= 0).all(axis=1) & (cells < side).all(axis=1)
    mask = np.zeros(len(height), dtype=bool)
    mask[band[inside]] = True
    cells = cells[inside].astype(np.int64)
    return mask, cells[:, 0] * side + cells[:, 1]


def scan_chunk(
    world: World, out: Path, season: str, traversal: int, start: int, stop: int
) -> np.ndarray:
    """Simulate and write scans ``start:stop`` of one traversal.

    Returns:
        int64 ``[stop - start, 7]`` per scan: returns, changed returns (vs the map season),
        returns in the MNTH band, changed returns in the band, pedestrian returns, occupied
        BEV cells (band, 76.8 m window), BEV cells holding a changed return.
    """
    with single_thread_blas():
        return _scan_chunk(world, out, season, traversal, start, stop)


def _scan_chunk(
    world: World, out: Path, season: str, traversal: int, start: int, stop: int
) -> np.ndarray:
    trip = world.traversals[season][traversal]
    changed_lut = world.present(season) ^ world.present(MAP_SEASON)
    stats = np.zeros((stop - start, 7), dtype=np.int64)
    for row, index in enumerate(range(start, stop)):
        scan = world.scan(season, traversal, index)
        labels = scan.labels
        path = out / season / "velodyne_sync" / f"{int(trip.stamps[index])}.bin"
        write_velodyne_sync(path, scan.xyz_velodyne, scan.intensity, scan.laser)
        write_bytes(object_ids_path(path), labels.astype("<u4").tobytes())
        dynamic = labels >= DYNAMIC_ID_MIN
        changed = dynamic.copy()
        changed[~dynamic] = changed_lut[labels[~dynamic]]
        band, cell_id = band_cells(scan, world.config.body_height_m)
        stats[row] = (
            len(labels),
            changed.sum(),
            band.sum(),
            (changed & band).sum(),
            dynamic.sum(),
            len(np.unique(cell_id)),
            len(np.unique(cell_id[changed[band]])),
        )
    return stats


def _tasks(world: World) -> list[tuple[str, int, int, int]]:
    out = []
    for season, trips in world.traversals.items():
        for k, trip in enumerate(trips):
            n = len(trip.stamps)
            out += [(season, k, a, min(a + CHUNK, n)) for a in range(0, n, CHUNK)]
    return out


def _scan_all(world: World, out: Path, progress: bool, workers: int) -> dict[str, np.ndarray]:
    from tqdm.auto import tqdm

    for season in SEASONS:
        for sub in ("velodyne_sync", "sim_object_ids"):
            (out / season / sub).mkdir(parents=True, exist_ok=True)
    tasks = _tasks(world)
    total = sum(t[3] - t[2] for t in tasks)
    results: dict[tuple[str, int, int, int], np.ndarray] = {}
    if workers > 1 and not can_fork():
        log.info("open3d is already loaded in this process: simulating in one process")
        workers = 1
    log.info("%d scans in %d process(es)", total, workers)
    if workers <= 1:
        with tqdm(total=total, desc="simulate scans", unit="scan", disable=not progress) as bar:
            for task in tasks:
                results[task] = scan_chunk(world, out, *task)
                bar.update(task[3] - task[2])
    else:
        # Importing open3d starts no thread (only its parallel calls do), so the children can
        # inherit the loaded module instead of each importing it again (~2 s).
        import open3d  # noqa: F401

        _WORKER.update(world=world, out=out)
        try:
            ctx = multiprocessing.get_context("fork")
            with ctx.Pool(workers, initializer=_init_worker) as pool:  # before tqdm's thread
                with tqdm(
                    total=total, desc="simulate scans", unit="scan", disable=not progress
                ) as bar:
                    for task, stats in pool.imap_unordered(_worker_chunk, tasks):
                        results[task] = stats
                        bar.update(task[3] - task[2])
        finally:
            _WORKER.clear()
    return {s: np.concatenate([results[t] for t in tasks if t[0] == s]) for s in SEASONS}


def _auto_workers(world: World) -> int:
    """Forked workers for a world of a few hundred scans (:func:`toolkit.core.parallel.auto_workers`)."""
    scans = sum(len(t.stamps) for trips in world.traversals.values() for t in trips)
    return auto_workers(scans, min_jobs=200) if can_fork() else 1


def _completed(out: Path, run: dict[str, Any]) -> dict[str, Any] | None:
    """The stored summary fields when ``out`` holds the complete world ``run``, else None."""
    marker = sim_dir(out) / COMPLETE
    if not marker.exists():
        return None
    done = read_json(marker)
    if done.get("run") != run:
        return None
    try:
        SimSummary(**{**done["summary"], "out": out})
    except (KeyError, TypeError):
        log.warning("%s: unreadable completion marker; simulating again", marker)
        return None
    log.info("%s already holds this world; nothing to do", out)
    return {**done["summary"], "out": out, "skipped": True}


def _adopt(out: Path) -> None:
    """Give a world written before run-folder manifests (the simulator's own marker
    ``sim/config.json``, no manifest) a manifest listing only the simulator's outputs, so
    nothing else in the folder is ever taken for the simulator's. It is simulated again."""
    config = sim_dir(out) / "config.json"
    if (out / MANIFEST).exists() or not config.is_file():
        return
    key = read_json(config)
    entries = sorted({p.relative_to(out).parts[0] for p in _outputs(out) if p.exists()})
    write_json(
        out / MANIFEST,
        {"kind": SIM_KIND, "key": key, "fingerprint": fingerprint(key), "complete": False,
         "entries": entries},
    )  # fmt: skip


def _replace_mode(out: Path, run: dict[str, Any], overwrite: bool) -> Overwrite:
    """``overwrite``, or "stale" when ``out`` holds this world from another simulator version
    (rewritten without being asked: the configuration is the user's, the files are stale)."""
    path = out / MANIFEST
    if overwrite or not path.is_file():
        return overwrite
    manifest = read_json(path)
    old = manifest.get("key")
    if manifest.get("kind") != SIM_KIND or not isinstance(old, dict):
        return False
    found = key_difference(old, run)
    if found is not None and key_difference({**old, "version": SIM_VERSION}, run) is None:
        log.warning("%s was written by another simulator version; simulating it again", out)
        return "stale"
    return False


def _write_world(
    out: Path,
    size: str,
    seed: int,
    cfg: SimConfig,
    run: dict[str, Any],
    progress: bool,
    workers: int | None,
    render: bool,
) -> dict[str, Any]:
    """Every file of the world, ``sim/complete.json`` last; returns the summary's record."""
    log.info("simulating the %s world, seed %d, into %s: %s", size, seed, out, run["config"])
    world = World(cfg, seed)
    write_json(sim_dir(out) / "config.json", run)
    write_truth(out, world)
    write_groundtruth_csvs(out, world)
    n_workers = _auto_workers(world) if workers is None else max(1, int(workers))
    stats = _scan_all(world, out, progress, n_workers)
    if render:
        render_world(world, sim_dir(out) / "world.png")
    record = summarise(world, out, size, stats).to_dict()
    for key in ("out", "wall_time_s", "skipped"):
        record.pop(key)
    write_json(sim_dir(out) / COMPLETE, {"run": run, "digest": world.digest(), "summary": record})
    return record


def simulate(
    out: Path | str,
    size: str = "small",
    seed: int = 0,
    *,
    config: SimConfig | None = None,
    progress: bool = True,
    overwrite: bool = False,
    workers: int | None = None,
    render: bool = True,
) -> SimSummary:
    """Write the synthetic cross-season world under ``out`` (NCLT layout + exact truth).

    Args:
        out: dataset root to write (``<date>/velodyne_sync``, ``ground_truth/``, ``sim/``).
        size: preset (``tiny``, ``small``, ``full``); ignored for the values when ``config``
            is given, but recorded.
        seed: every random draw derives from it; the same seed gives byte-identical files.
        config: the full configuration (default: the ``size`` preset).
        progress: show a tqdm bar over the scans.
        overwrite: rewrite a world the simulator wrote there, of any configuration (a folder
            of other data is refused all the same).
        workers: processes for the scans (default: 2 where they can be forked, see
            :func:`toolkit.core.parallel.can_fork`, and two cores are idle, else 1); outputs never depend on it.
        render: write ``sim/world.png``.
    Raises:
        ConfigError: ``out`` holds a complete world of another configuration (pass
            ``overwrite``), or a bad option.
    """
    started = time.perf_counter()
    out = Path(out)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    cfg = config if config is not None else sim_config(size)
    run = run_key(size, seed, cfg)
    _adopt(out)
    with open_run(out, SIM_KIND, run, overwrite=_replace_mode(out, run, overwrite)) as opened:
        done = _completed(out, run) if opened.done else None
        if done is not None:
            return SimSummary(**{**done, "wall_time_s": time.perf_counter() - started})
        opened.begin()
        _clear(out)  # what an interrupted run of this world left
        record = _write_world(out, size, seed, cfg, run, progress, workers, render)
        opened.commit(files=[str(p.relative_to(out)) for p in sim_dir(out).iterdir()])
    summary = SimSummary(**{**record, "out": out, "wall_time_s": time.perf_counter() - started})
    log.info(
        "wrote %d scans (%d places) in %.1f s",
        sum(summary.scans.values()),
        summary.places,
        summary.wall_time_s,
    )
    return summary
