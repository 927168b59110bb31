"""Season-pair experiments: detect with each localizer, score against both truths, sweep.

These are the steps the demo runs for every (map, live) pair, as library functions a
notebook can call one by one: :func:`diagnose_pair` (WFM with each localizer, exact and
data truth, scores with baselines), :func:`ms_sweep` (mask size, seed 001 Fig. 5),
:func:`th_sweep` (the truth's height threshold) and :func:`strategy_curve` (relevance
feedback: queries used vs mAP, seed 000 Fig. 7). Everything is cached in the pair's folder.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from diagnosis.change.detect import (
    DetectConfig,
    Detection,
    detect,
    live_indices,
    localizer_identity,
)
from diagnosis.change.dsl import STRATEGIES, DSLConfig, run_dsl
from diagnosis.change.wfm import WFMConfig
from diagnosis.evidence.baselines import baseline_maps
from diagnosis.localizer.protocol import Localizer
from diagnosis.score.protocol import Baselines, ProtocolConfig, baselines_for, score_maps
from diagnosis.score.scoring import ScoreConfig, score_detection, truths_for
from toolkit.core.config import replace, to_dict
from toolkit.core.io import read_json, write_json
from toolkit.core.runfolder import plain_json
from toolkit.image.preprocess import PreprocessResult
from toolkit.score.metrics import cell_level
from toolkit.truth.cells import CellTruth, sweep_th
from toolkit.truth.groundtruth import GroundTruthConfig

log = logging.getLogger(__name__)


def season_label(session: str) -> str:
    from toolkit.sim import SEASON_LABELS

    return SEASON_LABELS.get(session, session)


def pair_name(map_session: str, live_session: str) -> str:
    return f"{season_label(map_session)}->{season_label(live_session)}"


@dataclass
class PairResult:
    """Everything measured on one (map, live) season pair."""

    map_session: str
    live_session: str
    image_ids: np.ndarray
    detections: dict[str, Detection] = field(default_factory=dict)
    truths: dict[str, list[CellTruth]] = field(default_factory=dict)
    scores: dict[str, dict[str, Any]] = field(default_factory=dict)  # localizer -> truth -> ..
    _baselines: dict[str, Baselines] = field(default_factory=dict, repr=False)

    @property
    def name(self) -> str:
        return pair_name(self.map_session, self.live_session)

    def baselines(self, stacks: PreprocessResult, truth: str) -> Baselines:
        """The no-localizer baselines' per-image APs on the live images against ``truth``,
        computed once per pair: the presets, the learned evidence and the peers all stand
        beside the same ones (a third of the demo's scoring time was their recomputation)."""
        if truth not in self._baselines:
            images = stacks.stacks[self.live_session].float_images(self.image_ids)
            maps = baseline_maps(torch.from_numpy(images))
            self._baselines[truth] = baselines_for(maps, self.truths[truth])
        return self._baselines[truth]


def cached_detection(
    localizer: Localizer,
    stacks: PreprocessResult,
    live: str,
    config: DetectConfig,
    out: Path,
    *,
    indices: np.ndarray,
    map_session: str,
    progress: bool,
) -> Detection:
    """A detection, reused when ``out`` holds one of the same key (config, images, live
    stack and localizer), else made afresh in its place."""
    return detect(
        localizer,
        stacks.stacks[live],
        config,
        out,
        indices=indices,
        map_session=map_session,
        map_stack=stacks.stacks.get(map_session),
        overwrite="stale",
        progress=progress,
    )


def diagnose_pair(
    stacks: PreprocessResult,
    localizers: Mapping[str, Localizer],
    map_session: str,
    live_session: str,
    out: str | Path,
    *,
    detect_config: DetectConfig | None = None,
    score_config: ScoreConfig | None = None,
    truth_kinds: Sequence[str] = ("exact", "data"),
    progress: bool = True,
) -> PairResult:
    """WFM change maps of ``live_session`` with every localizer, scored on every truth."""
    out = Path(out)
    detect_config = detect_config or DetectConfig()
    score_config = score_config or ScoreConfig()
    ids = live_indices(stacks.stacks[live_session], detect_config.live)
    result = PairResult(map_session, live_session, ids)
    for kind in truth_kinds:
        result.truths[kind] = truths_for(
            stacks,
            map_session,
            live_session,
            ids,
            kind,  # type: ignore[arg-type]
            score_config.truth,
            cache=out,
            progress=progress,
        )
    oracle = result.truths.get("data")
    for name, localizer in localizers.items():
        det = cached_detection(
            localizer,
            stacks,
            live_session,
            detect_config,
            out / name / detect_config.method,
            indices=ids,
            map_session=map_session,
            progress=progress,
        )
        result.detections[name] = det
        result.scores[name] = {
            kind: score_detection(
                det,
                truths,
                stacks=stacks if kind == "exact" else None,
                oracle_truths=oracle,
                config=score_config,
            )
            for kind, truths in result.truths.items()
        }
        write_json(out / name / f"scores_{detect_config.method}.json", result.scores[name])
    return result


def preset_scores(
    stacks: PreprocessResult,
    localizers: Mapping[str, Localizer],
    pair: PairResult,
    out: str | Path,
    presets: Mapping[str, DetectConfig],
    *,
    truth: str = "exact",
    protocol: ProtocolConfig | None = None,
    progress: bool = False,
) -> dict[str, dict[str, Any]]:
    """localizer -> preset -> the protocol's figures (:mod:`diagnosis.score.protocol`: beside random
    and the best no-localizer baseline, with bootstrap intervals) on the pair's live images.

    A preset whose detection is already in ``out`` (same key) is read back, not recomputed;
    one with the settings the pair was diagnosed with is that detection.
    """
    truths = pair.truths[truth]
    base = pair.baselines(stacks, truth)
    table: dict[str, dict[str, Any]] = {}
    for name, localizer in localizers.items():
        table[name] = {}
        for preset, cfg in presets.items():
            det = _diagnosed_with(pair, name, cfg)
            if det is None:
                det = cached_detection(
                    localizer, stacks, pair.live_session, cfg,
                    Path(out) / name / f"preset-{preset}", indices=pair.image_ids,
                    map_session=pair.map_session, progress=progress,
                )  # fmt: skip
            table[name][preset] = score_maps(
                det.maps, truths, base, values=det.values, windows=det.windows,
                mode=det.mode, config=protocol,  # type: ignore[arg-type]
            )  # fmt: skip
    return table


def _diagnosed_with(pair: PairResult, localizer: str, config: DetectConfig) -> Detection | None:
    """The pair's own detection by ``localizer`` if it was made with ``config`` on the pair's
    images, else None."""
    det = pair.detections.get(localizer)
    if det is None or not np.array_equal(det.image_ids, pair.image_ids):
        return None
    return det if det.meta.get("config") == to_dict(config) else None


def pair_study(
    stacks: PreprocessResult,
    localizer: Localizer,
    pair: PairResult,
    *,
    wfm: WFMConfig | None = None,
    sides: Sequence[int] = (25, 50, 75, 100),
    truth: str = "exact",
    localizability_windows: int = 8,
) -> dict[str, Any]:
    """The study of :mod:`diagnosis.evidence.study` on a pair's live images: per-window columns and
    their correlations (live and map-twin answers to the same windows), and localizability
    per mask side and mode."""
    from diagnosis.change.wfm import wfm_windows
    from diagnosis.evidence.registry import EvidenceInputs, ask
    from diagnosis.evidence.study import localizability, study_correlations, window_study
    from diagnosis.evidence.twin import stack_twins

    wfm = wfm or WFMConfig()
    live, mstack = stacks.stacks[pair.live_session], stacks.stacks[pair.map_session]
    ids, truths = pair.image_ids, pair.truths[truth]
    images = torch.from_numpy(live.float_images(ids))
    targets = torch.as_tensor(live.places[ids])
    res = live.bev.resolution_m if live.bev is not None else 1.0
    twins = stack_twins(images, live.poses[ids], mstack)
    windows = wfm_windows(wfm, ids, *images.shape[-2:])
    x = EvidenceInputs(localizer, images, targets, windows, "keep", twins.images, res)
    study = window_study(ask(x), ask(x, "twin"), images, truths)
    rows = localizability(
        localizer, images, targets.numpy(), truths, sides, windows=localizability_windows,
        image_ids=ids,
    )  # fmt: skip
    return {"study": study, "correlations": study_correlations(study), "localizability": rows}


def ms_sweep(
    stacks: PreprocessResult,
    localizer: Localizer,
    pair: PairResult,
    sides: Sequence[int],
    out: str | Path,
    *,
    base: DetectConfig | None = None,
    truth: str = "exact",
    score_config: ScoreConfig | None = None,
    progress: bool = False,
) -> list[dict[str, float]]:
    """Cell mAP and region AP against the mask side ``MS`` (pixels of the live image)."""
    base = base or DetectConfig()
    rows = []
    for side in sides:
        cfg = replace(base, wfm=replace(base.wfm, mask_side=int(side)))
        det = cached_detection(
            localizer,
            stacks,
            pair.live_session,
            cfg,
            Path(out) / f"ms{side}",
            indices=pair.image_ids,
            map_session=pair.map_session,
            progress=progress,
        )
        s = score_detection(det, pair.truths[truth], config=score_config)
        rows.append(
            {
                "ms": float(side),
                "cell_map": s["cell"]["map"],
                "region_ap": s["region"]["ap"],
                "region_positive_rate": s["region"]["positive_rate"],
                "cell_positive_rate": s["cell"]["positive_rate"],
            }
        )
    return rows


def th_sweep(
    detection: Detection,
    data_truths: Sequence[CellTruth],
    th_values: Sequence[float],
    score_config: ScoreConfig | None = None,
) -> list[dict[str, float]]:
    """Cell mAP against the data truth relabelled at each height threshold TH (%)."""
    rows = []
    for th, truths in sweep_th(data_truths, th_values).items():
        s = cell_level(detection.maps, truths, cells=(score_config or ScoreConfig()).cells)
        rows.append({"th": th, "cell_map": s.mean_ap, "cell_positive_rate": s.mean_positive_rate})
    return rows


def strategy_curve(
    localizer: Localizer,
    stacks: PreprocessResult,
    pair: PairResult,
    query_fractions: Sequence[float],
    out: str | Path,
    *,
    truth: str = "exact",
    strategies: Sequence[str] | None = None,
    fusion: Any = None,
) -> dict[str, list[dict[str, float]]]:
    """Relevance feedback: queries used and cell mAP per strategy and fraction (cached).

    The ``M x N`` candidate answers are computed once and replayed to every strategy
    (:func:`diagnosis.change.dsl.run_dsl`), which gives the same maps as querying live.
    """
    path = Path(out) / "strategies.json"
    stack = stacks.stacks[pair.live_session]
    key = {
        "query_fractions": list(query_fractions),
        "images": pair.image_ids.tolist(),
        "truth": truth,
        "strategies": list(strategies or STRATEGIES),
        "fusion": to_dict(fusion) if fusion is not None else None,
        "live": stack.content,
        "localizer": localizer_identity(localizer),
    }
    if path.exists() and (saved := read_json(path)).get("key") == plain_json(key):
        return dict(saved["curves"])
    images = torch.from_numpy(stack.float_images(pair.image_ids))
    targets = stack.places[pair.image_ids]
    truths = pair.truths[truth]
    names = list(strategies or STRATEGIES)
    full = run_dsl(localizer, images, targets, DSLConfig(strategy="FULL")).queries
    curves: dict[str, list[dict[str, float]]] = {}
    for name in names:
        rows = []
        for fraction in [1.0] if name == "FULL" else query_fractions:
            cfg = DSLConfig(strategy=name, query_fraction=fraction)
            if fusion is not None:
                cfg = replace(cfg, fusion=fusion)
            result = run_dsl(localizer, images, targets, cfg, answers=full)
            s = cell_level(result.maps.numpy(), truths, cells=ScoreConfig().cells)
            rows.append(
                {
                    "query_fraction": float(fraction),
                    "queries": float(result.n_queries),
                    "cell_map": s.mean_ap,
                    "cell_map51": s.mean_interp_ap,
                }
            )
        curves[name] = rows
        log.info("%s: %s", name, [(r["queries"], round(r["cell_map"], 3)) for r in rows])
    write_json(path, {"key": key, "curves": curves})
    return curves


def plot_strategy_curves(
    curves: Mapping[str, Sequence[Mapping[str, float]]], title: str, path: str | Path
) -> Path:
    """Queries made vs cell mAP per strategy (seed 000 Fig. 7), from :func:`strategy_curve`."""
    from toolkit.render.plotting import plot_curves

    plot_curves(
        {
            name: ([r["queries"] for r in rows], [r["cell_map"] for r in rows])
            for name, rows in curves.items()
        },
        xlabel="queries made",
        ylabel="cell mAP (exact truth)",
        title=title,
        path=path,
    )
    return Path(path)


def default_detect_config(
    every: int, windows: int, side: int, fusion: Any = None, wfm: WFMConfig | None = None
) -> DetectConfig:
    cfg = DetectConfig()
    w = wfm or replace(cfg.wfm, windows=windows, mask_side=side)
    if fusion is not None:
        w = replace(w, fusion=fusion)
    return replace(cfg, live=replace(cfg.live, every=every), wfm=w)


__all__ = [
    "GroundTruthConfig",
    "PairResult",
    "cached_detection",
    "default_detect_config",
    "diagnose_pair",
    "ms_sweep",
    "pair_name",
    "pair_study",
    "plot_strategy_curves",
    "preset_scores",
    "season_label",
    "strategy_curve",
    "th_sweep",
]
