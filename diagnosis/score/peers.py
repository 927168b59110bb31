"""Peers in the protocol: a change detector that needs no localizer (DUFOMap,
:mod:`diagnosis.change.dufomap`) scored as the localizer's evidence is, and beside it.

:func:`peer_figures` gives the peer the protocol's figures (:func:`diagnosis.score.protocol.
score_maps`: cell level per side and region level, beside random and the best no-localizer
baseline, paired-bootstrap intervals) plus, per reference (the default evidence through each
localizer, on the same images), ``versus``: the reference's mean cell AP over the peer's per
side, with its paired interval (above 1: the localizer's evidence wins). Its time per live
image stands beside the reference's (:func:`seconds_per_image`).

:func:`dufomap_pair` is the one orchestration the demo and the benchmark call: DUFOMap on a
pair's live images (a cached detection folder), scored so.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from diagnosis.change.detect import Detection
from diagnosis.change.dufomap import DufomapConfig
from diagnosis.change.wfm import WFMConfig
from diagnosis.score.protocol import (
    Baselines,
    ProtocolConfig,
    baselines_for,
    score_maps,
    side_scores,
)
from toolkit.image.preprocess import PreprocessResult
from toolkit.score.bootstrap import format_interval, ratio_of_means
from toolkit.truth.cells import CellTruth


def versus(
    reference: np.ndarray, peer: np.ndarray, truths: Sequence[CellTruth], config: ProtocolConfig
) -> dict[str, dict[str, float]]:
    """Per side: mean cell AP of ``reference`` maps ``[B, H, W]`` over that of the ``peer``'s
    ``[B, H', W']`` (any resolution: both are resampled onto the truth grid), paired interval."""
    ours, theirs = side_scores(reference, truths), side_scores(peer, truths)
    return {
        side: ratio_of_means(
            ours[side].ap, theirs[side].ap, resamples=config.resamples, seed=config.seed
        ).to_dict()
        for side in ours
    }


def peer_figures(
    detection: Detection,
    truths: Sequence[CellTruth],
    baselines: Baselines,
    image_size: int,
    *,
    references: Mapping[str, np.ndarray] | None = None,
    config: ProtocolConfig | None = None,
) -> dict[str, Any]:
    """The protocol's figures of a peer's detection (module docstring).

    Args:
        detection: the peer's maps ``[B, G, G]`` and window values ``[B, M]`` on windows of
            its grid (:func:`diagnosis.change.dufomap_detect.region_values`).
        baselines: the no-localizer baselines of the same ``B`` live images.
        image_size: the live BEV image's side [px] (the baselines' windows are in its pixels).
        references: name -> change maps ``[B, H, W]`` of the same images (the default evidence).
    """
    config = config or ProtocolConfig()
    scale = detection.maps.shape[1] // image_size
    fig = score_maps(
        detection.maps, truths, baselines, values=detection.values,
        windows=detection.windows // scale, mode="keep", config=config,
    )  # fmt: skip
    fig["seconds_per_image"] = detection.meta.get("seconds_per_image")
    fig["versus"] = {
        name: versus(maps, detection.maps, truths, config)
        for name, maps in (references or {}).items()
    }
    return fig


def seconds_per_image(run: Callable[[np.ndarray], Any], ids: np.ndarray, count: int = 16) -> float:
    """Wall time per image of ``run(ids[:count])`` (a detection of that many live images)."""
    sub = np.asarray(ids)[:count]
    t0 = time.perf_counter()
    run(sub)
    return (time.perf_counter() - t0) / max(len(sub), 1)


def dufomap_pair(
    stacks: PreprocessResult,
    map_session: str,
    live_session: str,
    ids: np.ndarray,
    truths: Sequence[CellTruth],
    out: str | Path,
    *,
    config: DufomapConfig | None = None,
    wfm: WFMConfig | None = None,
    references: Mapping[str, np.ndarray] | None = None,
    protocol: ProtocolConfig | None = None,
    baselines: Baselines | None = None,
    progress: bool = False,
) -> tuple[Detection, dict[str, Any]]:
    """DUFOMap on live images ``ids`` of a pair (its detection kept in ``out``, reused when
    up to date) and its figures beside ``references`` and the no-localizer ``baselines`` of
    those images (computed here when not given)."""
    from diagnosis.change.dufomap_detect import detect_dufomap
    from diagnosis.evidence.baselines import baseline_maps

    live = stacks.stacks[live_session]
    det = detect_dufomap(
        stacks, live_session, map_session, out, config=config, wfm=wfm, indices=ids,
        overwrite="stale", progress=progress,
    )  # fmt: skip
    if baselines is None:
        baselines = baselines_for(baseline_maps(torch.from_numpy(live.float_images(ids))), truths)
    fig = peer_figures(
        det, truths, baselines, live.shape[-1], references=references, config=protocol
    )  # fmt: skip
    fig["setting"] = det.meta["config"]["dufomap"]
    fig["integrated"] = det.meta.get("integrated")
    return det, fig


def render_versus(name: str, fig: Mapping[str, Any]) -> str:
    """One line per reference: its cell AP over the peer's per side, with intervals."""
    lines = [f"  {name}: {fig.get('seconds_per_image', float('nan')):.2f} s per live image"]
    for ref, sides in fig.get("versus", {}).items():
        parts = ", ".join(f"{side} {format_interval(r)}" for side, r in sides.items())
        lines.append(f"  {ref} / {name} cell AP: {parts}")
    return "\n".join(lines)


def pair_peers(
    stacks: PreprocessResult,
    localizers: Mapping[str, Any],
    pair: Any,
    out: str | Path,
    detect_config: Any,
    *,
    truth: str = "exact",
    setting: str = "demo",
    progress: bool = False,
) -> dict[str, dict[str, Any]]:
    """The demo's peer rows for one season pair (:class:`diagnosis.score.experiments.PairResult`
    with its default-evidence detections): DUFOMap at :data:`DUFOMAP_PRESETS` ``setting`` on
    the pair's live images, its regions on the default evidence's windows, beside each
    localizer's default evidence, with each side's time per live image."""
    from diagnosis.change.detect import detect
    from diagnosis.change.dufomap import DUFOMAP_PRESETS

    references = {name: det.maps for name, det in pair.detections.items()}
    _, fig = dufomap_pair(
        stacks, pair.map_session, pair.live_session, pair.image_ids, pair.truths[truth], out,
        config=DUFOMAP_PRESETS[setting], wfm=detect_config.wfm, references=references,
        baselines=pair.baselines(stacks, truth), progress=progress,
    )  # fmt: skip
    live, maps = stacks.stacks[pair.live_session], stacks.stacks.get(pair.map_session)

    def run(localizer: Any) -> Callable[[np.ndarray], Any]:
        return lambda ids: detect(
            localizer, live, detect_config, None, indices=ids, map_session=pair.map_session,
            map_stack=maps, progress=False,
        )  # fmt: skip

    fig["reference_seconds_per_image"] = {
        name: seconds_per_image(run(loc), pair.image_ids) for name, loc in localizers.items()
    }
    return {"dufomap": {setting: fig}}
