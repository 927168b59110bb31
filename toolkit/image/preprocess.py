"""The preprocessing step: every session of a dataset -> an image stack, plus the place table.

``preprocess(data, out, config)`` is the one library function behind ``mapdiag preprocess``
and the notebooks. It skips sessions whose stack is up to date and writes the resolved
configuration beside its outputs. The output folder is a run folder (:mod:`toolkit.core.runfolder`)
keyed by the resolved configuration: preprocessing with other settings into it is refused
unless ``overwrite`` (which rebuilds everything), so it never ends as a mix of stacks made
two ways; its manifest, written last, pins the content of each session's stack, and
:func:`open_stacks` refuses a folder whose stacks changed since.
"""

from __future__ import annotations

import logging
import multiprocessing
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from toolkit.core.config import check_fields, param, to_dict
from toolkit.core.errors import ConfigError, DatasetError, ScanError
from toolkit.core.io import read_json, write_json
from toolkit.core.parallel import auto_workers
from toolkit.core.runfolder import MANIFEST, Run, key_difference, open_run, read_manifest
from toolkit.datasets import detect_format, list_sessions, open_session
from toolkit.datasets.scan import Session
from toolkit.image.bev import BEVConfig, bev_record, preset
from toolkit.image.places import PlaceConfig, PlaceTable
from toolkit.image.stacks import STACK_VERSION, ImageStack, build_stack, is_up_to_date, stack_params

log = logging.getLogger(__name__)

PREPROCESS_KIND = "preprocess output"

#: Sensor-origin height above ground per format where the dataset documents it (KITTI:
#: HDL-64E 1.73 m, KITTI setup page). Others are estimated from the clouds.
KNOWN_HEIGHT_OFFSETS_M = {"kitti": 1.73}
#: Spread of the sampled scans' ground levels [m] above which preprocess suggests the terrain band.
SLOPED_SPREAD_M = 0.5


@dataclass(frozen=True)
class PreprocessConfig:
    preset: str = param("cpu", "BEV preset: cpu (128 px, 0.6 m), wide (256, 0.3), fine (256, 0.05)")
    size: int | None = param(None, "image side [px] (default: the preset's)", ">= 1")
    resolution_m: float | None = param(None, "pixel size [m] (default: the preset's)", "> 0")
    z_min_m: float | None = param(
        None, "lowest height above ground kept [m] (default: the preset's)"
    )
    z_max_m: float | None = param(
        None, "highest height above ground kept [m] (default: the preset's)"
    )
    height_offset_m: float | None = param(
        None,
        "sensor z -> height above ground [m] (default: simulator body height, KITTI "
        "1.73, else estimated from the clouds)",
    )
    terrain_cell_m: float = param(
        0.0, "keep heights above each scan's own terrain, estimated on cells of this side [m] "
        "(sloped ground; 0: above one level under the sensor; then no height offset)", ">= 0",
    )  # fmt: skip
    gravity_align: bool = param(True, "level clouds by their pose's roll/pitch first")
    map_session: str | None = param(None, "session whose images define the place classes")
    places: PlaceConfig = field(default_factory=PlaceConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        self.bev(self.height_offset_m or 0.0)  # a bad preset or value: said before any scan
        if self.terrain_cell_m and self.height_offset_m:
            raise ConfigError(
                f"height_offset_m {self.height_offset_m:g} with terrain_cell_m "
                f"{self.terrain_cell_m:g}: heights above the terrain need no offset; give only one of them"
            )
        if self.terrain_cell_m and not self.gravity_align:
            raise ConfigError("terrain_cell_m needs gravity_align: the terrain is levelled")

    def bev(self, height_offset_m: float) -> BEVConfig:
        """The BEV configuration: the preset with the fields given here (validated)."""
        given = {
            "size": self.size,
            "resolution_m": self.resolution_m,
            "z_min_m": self.z_min_m,
            "z_max_m": self.z_max_m,
        }
        overrides = {k: v for k, v in given.items() if v is not None}
        return preset(
            self.preset, height_offset_m=height_offset_m, terrain_cell_m=self.terrain_cell_m,
            **overrides,
        )  # fmt: skip


@dataclass
class PreprocessResult:
    out: Path
    stacks: dict[str, ImageStack]
    places: PlaceTable
    map_session: str
    bev: BEVConfig | None  # None for camera-image stacks

    @property
    def source(self) -> tuple[Path, str]:
        """The dataset root these stacks were made from and its format (from ``config.json``)."""
        setup = read_json(self.out / "config.json")
        return Path(setup["data"]), str(setup["format"])


def estimate_height_offset(session: Session, samples: int = 8) -> float:
    """Sensor height above ground [m], from the lowest points around the sensor.

    The 5th percentile of z within 3-15 m of the sensor is ground on a road; the median over
    a few scans spread along the session rejects odd ones.
    """
    picks = np.linspace(0, len(session) - 1, min(samples, len(session))).astype(int)
    levels = []
    for i in picks:
        try:
            xyz = session.read(int(i), labels=False).xyz
        except ScanError:  # a bad scan is skipped by the stack too; it must not stop this
            continue
        r = np.hypot(xyz[:, 0], xyz[:, 1])
        near = xyz[(r > 3.0) & (r < 15.0), 2]
        if len(near) > 100:
            levels.append(float(np.percentile(near, 5)))
    if not levels:
        raise DatasetError(f"session {session.name}: cannot estimate the ground level")
    spread = max(levels) - min(levels)
    if spread > SLOPED_SPREAD_M:  # BALM: 1.5 m; the simulated worlds: 0.05-0.07 m
        log.warning(
            "session %s: the ground under the sensor lies %.1f m higher in some scans than in "
            "others (sloped ground?): one height offset cuts the band differently per scan; "
            "`--terrain-cell-m 2` keeps heights above each scan's own terrain",
            session.name, spread,
        )  # fmt: skip
    return -float(np.median(levels))


def default_height_offset(data: Path, format: str, session: Session) -> float:
    sim_config = data / "sim" / "config.json"
    if sim_config.exists():
        saved = read_json(sim_config)
        return float(saved.get("body_height_m", saved.get("config", {}).get("body_height_m")))
    if format in KNOWN_HEIGHT_OFFSETS_M:
        return KNOWN_HEIGHT_OFFSETS_M[format]
    offset = estimate_height_offset(session)
    log.info("%s: estimated sensor height above ground %.2f m", session.name, offset)
    return offset


def default_map_session(sessions: Sequence[str]) -> str:
    """NCLT's first date used by the papers (2012-01-22) when present, else the first session."""
    return "2012-01-22" if "2012-01-22" in sessions else sessions[0]


def preprocess(
    data: str | Path,
    out: str | Path | None = None,
    config: PreprocessConfig | None = None,
    *,
    format: str | None = None,
    sessions: Sequence[str] | None = None,
    overwrite: bool = False,
    progress: bool = True,
    workers: int | None = None,
) -> PreprocessResult:
    """Build the image stack of every session under ``data`` and the place table.

    Args:
        data: dataset root.
        out: where stacks go (default ``<data>/stacks/<preset>``).
        config: BEV and place parameters.
        format: dataset format (default: detected).
        sessions: sessions to process (default: all found).
        overwrite: rebuild everything, even when up to date or made with other settings
            (without it, a folder made with other settings is refused).
        workers: processes for the stacks (default: 2 spawned ones for a few thousand scans
            where two cores are idle, :func:`toolkit.core.parallel.auto_workers`); outputs never
            depend on it.
    Returns:
        The stacks by session, the place table and the resolved BEV parameters.
    """
    config = config or PreprocessConfig()
    data = Path(data)
    format = format or detect_format(data)
    found = list_sessions(format, data)
    names = list(sessions) if sessions else found
    missing = sorted(set(names) - set(found))
    if missing:
        raise DatasetError(f"{data}: no session(s) {missing} (found: {found})")
    map_session = config.map_session or default_map_session(names)
    if map_session not in names:
        raise ConfigError(f"map session {map_session!r} is not among the sessions {names}")
    out = Path(out) if out is not None else data / "stacks" / config.preset

    opened = {name: open_session(format, data, name) for name in names}
    offset = 0.0 if config.terrain_cell_m else config.height_offset_m
    if offset is None:
        offset = default_height_offset(data, format, opened[map_session])
    bev = config.bev(offset)

    key = {
        "version": STACK_VERSION,
        "format": format,
        "map_session": map_session,
        "preset": config.preset,
        "bev": bev_record(bev),
        "gravity_align": config.gravity_align,
        "places": to_dict(config.places),
    }
    info = {"data": str(data.resolve()), "format": format, "preprocess": to_dict(config)}
    # The dataset's own folders (the default output, <data>/stacks, is mapdiag's).
    inputs = [p for p in data.iterdir() if p.name != "stacks"] if data.is_dir() else [data]
    with open_run(out, PREPROCESS_KIND, key, overwrite=overwrite, reads=inputs) as run:
        params = stack_params(bev, config.gravity_align, config.preset)
        if run.done and _all_fresh(run, opened, params):
            log.info("%s: up to date, skipped", out)
            return open_stacks(out)
        run.begin()
        options = {
            "gravity_align": config.gravity_align,
            "preset": config.preset,
            "overwrite": True if overwrite else "stale",  # this folder's stacks are ours
        }
        stacks = _build_stacks(opened, data, format, out, bev, options, progress, workers)
        places = PlaceTable.build(stacks[map_session].xy, config.places)
        commit_stacks(run, stacks, places, map_session, {**info, "bev": bev_record(bev)})
    log.info(
        "%s: %d stacks, %d places (map session %s)", out, len(stacks), len(places), map_session
    )
    return PreprocessResult(out, stacks, places, map_session, bev)


def _build_one(job: tuple[str, Path, str, Path, BEVConfig, dict[str, Any]]) -> str:
    """One stack in a spawned worker, which opens its session itself (nothing to pickle but
    names and settings)."""
    format, data, name, out_dir, bev, options = job
    build_stack(open_session(format, data, name), out_dir, bev, progress=False, **options)
    return name


def _build_stacks(
    opened: dict[str, Session],
    data: Path,
    format: str,
    out: Path,
    bev: BEVConfig,
    options: dict[str, Any],
    progress: bool,
    workers: int | None,
) -> dict[str, ImageStack]:
    """Every session's stack, in spawned processes (two unless ``workers`` says; largest
    session first) for a dataset of some thousand scans on a machine with a core to spare,
    else one after the other.

    Spawned, not forked: this process may have run open3d, whose thread pool must not be
    forked; a spawned worker costs ~2 s to start, so small datasets stay in this process.
    """
    names = sorted(opened, key=lambda n: -len(opened[n]))
    scans = sum(len(s) for s in opened.values())
    wanted = workers if workers is not None else auto_workers(scans // 1000, min_jobs=2)
    log.info("%d scans in %d process(es)", scans, min(wanted, len(names)))
    if min(wanted, len(names)) < 2:
        return {n: build_stack(opened[n], out / n, bev, progress=progress, **options)
                for n in opened}  # fmt: skip
    from tqdm.auto import tqdm

    jobs = [(format, data, n, out / n, bev, options) for n in names]
    with multiprocessing.get_context("spawn").Pool(min(wanted, len(names))) as pool:
        done = pool.imap_unordered(_build_one, jobs)
        for name in tqdm(done, total=len(jobs), desc="stacks", disable=not progress):
            log.info("%s: stack written", out / name)
        pool.close()  # let the workers exit on their own: a terminated spawn pool leaks a
        pool.join()  # semaphore (Python's resource tracker warns of it at exit)
    return {n: ImageStack(out / n) for n in opened}


def _all_fresh(run: Run, opened: dict[str, Session], params: dict[str, object]) -> bool:
    """Whether the committed folder lists exactly these sessions, each still up to date."""
    listed = (run.previous or {}).get("stacks", {})
    if set(listed) != set(opened):
        return False
    for name, session in opened.items():
        path = run.folder / name
        if not is_up_to_date(path, session, params) or ImageStack(path).content != listed[name]:
            return False
    return True


def commit_stacks(
    run: Run,
    stacks: dict[str, ImageStack],
    places: PlaceTable,
    map_session: str,
    info: dict[str, object],
) -> None:
    """Label every stack with ``places``, write ``places.csv`` and ``config.json`` and commit
    the folder, pinning each stack's content (``run`` has begun)."""
    places.save(run.folder / "places.csv")
    for stack in stacks.values():
        stack.set_places(places.labels(stack.xy), places)
    write_json(
        run.folder / "config.json",
        {**info, "sessions": list(stacks), "map_session": map_session},
    )
    run.commit(
        files=["places.csv", "config.json"],
        stacks={name: stack.content for name, stack in stacks.items()},
    )


def open_stacks(out: str | Path) -> PreprocessResult:
    """Reopen what :func:`preprocess` wrote at ``out``; refuses an incomplete or mixed folder
    (a stack rewritten since, e.g. by a concurrent run with other settings) by name."""
    out = Path(out)
    if not out.is_dir():
        raise DatasetError(f"{out}: does not exist (give the output folder of mapdiag preprocess)")
    if not (out / MANIFEST).exists() and not (out / "config.json").exists():
        raise DatasetError(f"{out}: no preprocessed stacks here (no {MANIFEST})")
    manifest = read_manifest(out, PREPROCESS_KIND, "rerun `mapdiag preprocess`")
    cfg = read_json(out / "config.json")
    stacks = {}
    for name in cfg["sessions"]:
        stack = ImageStack(out / name)
        if stack.content != manifest["stacks"].get(name):
            found = key_difference({"bev": cfg.get("bev")}, {"bev": stack.meta.get("bev")})
            why = f" ({found[0]} {found[1]!r} in config.json, {found[2]!r} here)" if found else ""
            raise DatasetError(
                f"{stack.path}: not the stack {out} was made with{why}: the folder is mixed; "
                "rerun `mapdiag preprocess` (with --overwrite for other settings)"
            )
        stacks[name] = stack
    bev = next(iter(stacks.values())).bev
    return PreprocessResult(
        out, stacks, PlaceTable.load(out / "places.csv"), cfg["map_session"], bev
    )
