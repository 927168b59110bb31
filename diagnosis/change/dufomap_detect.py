"""The detect step of the DUFOMap peer: ``mapdiag detect STACKS --method dufomap``.

The input is a ``mapdiag preprocess`` stacks folder, as for every method; DUFOMap needs the
raw scans and poses of both sessions, which the stacks do not hold, so they are reopened from
the dataset the stacks record (``config.json``: its root and format) and checked against the
stacks' scan lists (:func:`raw_sessions`). The result is a :class:`Detection` folder like the
localizer's (maps on the 0.3 m evaluation grid, the default evidence's WFM windows scored by
the map's mean over each, as the no-localizer baselines are), so ``mapdiag score`` and the
protocol read it unchanged (:func:`detect_dufomap`).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from diagnosis.change.dufomap import DufomapConfig, dufomap_changes
from toolkit.core.config import to_dict
from toolkit.core.errors import ConfigError, DatasetError
from toolkit.core.runfolder import Overwrite, fingerprint, open_run
from toolkit.datasets.scan import Session

if TYPE_CHECKING:
    from diagnosis.change.detect import Detection, LiveConfig
    from diagnosis.change.wfm import WFMConfig
    from toolkit.image.preprocess import PreprocessResult

log = logging.getLogger(__name__)


def raw_sessions(
    stacks: PreprocessResult, map_session: str, live_session: str
) -> tuple[Session, Session]:
    """The raw scans and poses of both sessions, reopened from the dataset the stacks record
    (``config.json``: its root and format), checked against the stacks' scan lists.

    Raises:
        ConfigError: a session the stacks lack, a dataset that cannot be read where the stacks
            say it lies, or one whose scans are not those the stacks were made from.
    """
    from toolkit.datasets import open_session

    for name in (map_session, live_session):
        if name not in stacks.stacks:
            raise ConfigError(
                f"{stacks.out}: no stack of session {name!r} (it holds {', '.join(stacks.stacks)})"
            )
    try:
        data, fmt = stacks.source
    except (OSError, KeyError) as exc:
        raise ConfigError(
            f"{stacks.out / 'config.json'}: does not record the dataset the stacks were made "
            f"from ({exc}); the dufomap peer needs its raw scans"
        ) from exc
    hint = (
        f"the dufomap peer reads the raw scans and poses from the dataset the stacks record "
        f"({stacks.out / 'config.json'}: {fmt} at {data}); put the dataset back there or "
        "preprocess it again where it lies"
    )
    sessions = []
    for name in (map_session, live_session):
        try:
            session = open_session(fmt, data, name)
        except (OSError, DatasetError, ConfigError) as exc:
            raise ConfigError(f"{data}: cannot read session {name!r} ({exc}); {hint}") from exc
        stack = stacks.stacks[name]
        idx = np.asarray(stack.scan_index)
        if len(idx) and (
            idx.max() >= len(session) or not np.array_equal(session.stamps[idx], stack.stamps)
        ):
            raise ConfigError(
                f"{data}: session {name!r} holds other scans than its stack {stack.path} was "
                f"made from ({len(session)} scans, stamps differ); {hint}"
            )
        sessions.append(session)
    return sessions[0], sessions[1]


def region_values(
    maps: np.ndarray, windows: np.ndarray, image_size: int
) -> tuple[np.ndarray, np.ndarray]:
    """Region level for maps ``[B, G, G]``: each ``keep`` window ``[B, M, 4]`` (pixels of the
    ``image_size`` live image) on the map's grid and the map's mean over it ``[B, M]``, the
    way the no-localizer baselines are scored at region level."""
    from diagnosis.evidence.baselines import window_means

    scale = maps.shape[1] / image_size
    if scale != int(scale):
        raise ConfigError(
            f"the change-map grid {maps.shape[1]} is no multiple of the image {image_size}"
        )
    grid_windows = np.asarray(windows, dtype=np.int64) * int(scale)
    return grid_windows, window_means(maps, grid_windows, "keep").astype(np.float32)


def detect_dufomap(
    stacks: PreprocessResult,
    live_session: str,
    map_session: str | None = None,
    out: str | Path | None = None,
    *,
    config: DufomapConfig | None = None,
    live: LiveConfig | None = None,
    wfm: WFMConfig | None = None,
    cell_m: float = 0.3,
    indices: np.ndarray | None = None,
    overwrite: Overwrite = False,
    progress: bool = True,
) -> Detection:
    """``mapdiag detect --method dufomap``: a :class:`Detection` of the live images (the same
    selection as every method, :func:`live_indices`) whose maps are DUFOMap's change maps on
    the evaluation grid, so ``mapdiag score`` scores it unchanged. Region level: the WFM
    windows of ``wfm`` (the default evidence's), each scored by the map's mean over it.

    ``out`` is a run folder keyed by the settings, both stacks' content and the images.
    """
    from diagnosis.change.detect import DETECTION_KIND, Detection, LiveConfig, live_indices
    from diagnosis.change.wfm import WFMConfig, wfm_windows

    config, live, wfm = config or DufomapConfig(), live or LiveConfig(), wfm or WFMConfig()
    map_session = map_session or stacks.map_session
    if live_session == map_session:
        raise ConfigError(
            f"the live session {live_session!r} is the map session: nothing to compare"
        )
    map_raw, live_raw = raw_sessions(stacks, map_session, live_session)
    stack = stacks.stacks[live_session]
    ids = live_indices(stack, live) if indices is None else np.asarray(indices, dtype=np.int64)
    if len(ids) == 0:
        raise ConfigError(f"{stack.path}: no live image lies in a place class")
    key = {
        "method": "dufomap",
        "config": to_dict(config),
        "live": {"session": live_session, "stack": stack.content},
        "map": {"session": map_session, "stack": stacks.stacks[map_session].content},
        "images": fingerprint(ids.tolist()),
        "windows": to_dict(wfm),
        "cell_m": cell_m,
    }

    def make() -> Detection:
        assert stack.bev is not None
        t0 = time.perf_counter()
        found = dufomap_changes(
            map_raw, live_raw, stack.scan_index[ids], stack.bev, cell_m, config, progress
        )
        windows, values = region_values(
            found.maps, wfm_windows(wfm, ids, *stack.shape[1:]).numpy(), stack.shape[1]
        )
        zeros = np.zeros(values.shape, dtype=np.float32)
        meta = {
            "config": {"method": "dufomap", "dufomap": to_dict(config), "wfm": to_dict(wfm)},
            "live_session": live_session,
            "map_session": map_session,
            "live_stack": str(stack.path),
            "live_content": stack.content,
            "localizer": "dufomap",
            "localizer_accuracy": {},
            "images": len(ids),
            "seconds": {**found.seconds, "total": time.perf_counter() - t0},
            "seconds_per_image": (time.perf_counter() - t0) / len(ids),
            "integrated": found.integrated,
        }
        return Detection(
            maps=found.maps, image_ids=ids, windows=windows, ranks=zeros.astype(np.int64),
            entropy=zeros, probs=zeros, values=values, active=np.ones(values.shape, dtype=bool),
            mode="keep", meta=meta,
        )  # fmt: skip

    if out is None:
        return make()
    reads = [stack.path, stacks.stacks[map_session].path]
    with open_run(out, DETECTION_KIND, key, overwrite=overwrite, reads=reads) as run:
        if run.done:
            log.info("%s: up to date, skipped", out)
            return Detection.load(out)
        run.begin()
        detection = make()
        detection.write(Path(out))
        run.commit()
    return detection
