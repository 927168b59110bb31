"""The scoring step: change maps against ground truth, with their baselines.

``truths_for(...)`` builds (and caches on disk) the change ground truth of a detection's live
images: ``exact`` from the simulator's object ids, or ``data`` from registration and height
differencing (the only kind real datasets have). ``score_detection(detection, truths)``
computes the cell-level mAP (all-point and seed 000's 51-point), the region-level AP over the
masked windows (seed 001), point-level rates, and beside them the random baseline and the
geometric oracle, each with its positive rate.

Cells ranked: by default those occupied in the live scan or the map. A sparse LiDAR BEV image
is ~99% empty cells, which cannot change; ranking them too (seed 000's "all", still computed
and reported as ``cell_all``) rewards any detector for knowing where the scan has points --
an occupancy-only map scores ~30x the random baseline on the tiny world while saying nothing
about change -- so the random baseline over all cells is no yardstick.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from diagnosis.change.detect import Detection
from toolkit.core.config import check_fields, key_dict, param
from toolkit.core.errors import ConfigError
from toolkit.core.io import atomic_path, read_json, write_json
from toolkit.core.runfolder import record_entry
from toolkit.datasets import open_session
from toolkit.image.bev import bev_record
from toolkit.image.preprocess import PreprocessResult
from toolkit.score.metrics import (
    cell_level,
    cell_levels,
    oracle_scores,
    random_scores,
    region_level,
)
from toolkit.score.points import point_level, truth_flag_rates
from toolkit.truth.cells import CellTruth
from toolkit.truth.exact import truth_exact
from toolkit.truth.groundtruth import LATE_FIELDS as TRUTH_LATE_FIELDS
from toolkit.truth.groundtruth import GroundTruthConfig, truth_from_data
from toolkit.truth.pasted import is_pasted, point_changed, truths_pasted
from toolkit.truth.registration import Registration

log = logging.getLogger(__name__)

TruthKind = Literal["exact", "data"]


@dataclass(frozen=True)
class ScoreConfig:
    truth: GroundTruthConfig = field(default_factory=GroundTruthConfig)
    cells: Literal["all", "occupied"] = param(
        "occupied",
        "cells ranked per image: occupied (by the live scan or the map) or all (seed 000)",
    )
    seed: int = param(0, "seed of the random baseline", ">= 0")

    def __post_init__(self) -> None:
        check_fields(self)


_ARRAYS = ("changed", "live_height", "map_height", "live_occupied", "map_occupied", "live_seen")


def save_truths(path: Path, truths: Sequence[CellTruth], key: dict[str, Any]) -> None:
    """Cache truths: one ``.npz`` of stacked grids, then a ``.json`` with scalars and ``key``."""
    arrays = {name: np.stack([getattr(t, name) for t in truths]) for name in _ARRAYS}
    arrays["map_seen"] = np.stack([t.map_seen for t in truths])
    arrays["poses"] = np.stack([t.T_world_sensor for t in truths])
    with atomic_path(path.with_suffix(".npz"), suffix=".npz") as tmp:
        np.savez_compressed(tmp, **arrays)  # type: ignore[arg-type]
    scalars = [
        {
            "cell_m": t.cell_m,
            "source": t.source,
            "th_percent": t.th_percent,
            "tolerance_cells": t.tolerance_cells,
            "scan_index": t.scan_index,
            "stamp": t.stamp,
            "registration": None
            if t.registration is None
            else {
                "transform": t.registration.transform.tolist(),
                "fitness": t.registration.fitness,
                "rmse": t.registration.rmse,
                "method": t.registration.method,
                "accepted": t.registration.accepted,
                "reason": t.registration.reason,
                "prior_fitness": t.registration.prior_fitness,
            },
        }
        for t in truths
    ]
    write_json(path.with_suffix(".json"), {"key": key, "truths": scalars})


def load_truths(path: Path, key: dict[str, Any]) -> list[CellTruth] | None:
    """Cached truths made with the same ``key``, else None."""
    meta_path, npz_path = path.with_suffix(".json"), path.with_suffix(".npz")
    if not (meta_path.exists() and npz_path.exists()):
        return None
    meta = read_json(meta_path)
    if meta.get("key") != key:
        return None
    with np.load(npz_path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    out = []
    for i, s in enumerate(meta["truths"]):
        reg = s["registration"]
        out.append(
            CellTruth(
                **{name: arrays[name][i] for name in (*_ARRAYS, "map_seen")},
                cell_m=s["cell_m"],
                source=s["source"],
                th_percent=s["th_percent"],
                tolerance_cells=s["tolerance_cells"],
                scan_index=s["scan_index"],
                stamp=s["stamp"],
                registration=None
                if reg is None
                else Registration(**{**reg, "transform": np.asarray(reg["transform"])}),
                T_world_sensor=arrays["poses"][i],
            )
        )
    return out


def truths_for(
    stacks: PreprocessResult,
    map_session: str,
    live_session: str,
    image_ids: np.ndarray,
    kind: TruthKind,
    config: GroundTruthConfig | None = None,
    cache: Path | None = None,
    progress: bool = True,
) -> list[CellTruth]:
    """Ground truth of live stack images ``image_ids`` against ``map_session``."""
    config = config or GroundTruthConfig()
    data, fmt = stacks.source
    live_stack = stacks.stacks[live_session]
    if live_stack.bev is None:
        raise ConfigError(f"{live_stack.path}: ground truth needs a BEV stack")
    scan_idx = live_stack.scan_index[np.asarray(image_ids)]
    key = {
        "kind": kind,
        "map": map_session,
        "live": live_session,
        "scans": [int(i) for i in scan_idx],
        "config": key_dict(config, TRUTH_LATE_FIELDS),
        "bev": bev_record(live_stack.bev),
    }
    if config.unchanged_kinds and (kind == "data" or is_pasted(data)):
        raise ConfigError(
            f"{data}: unchanged_kinds {list(config.unchanged_kinds)} needs the exact truth of a "
            "simulated world (object kinds); this is the truth from data or of pasted objects"
        )
    path = cache / f"truth_{kind}_{map_session}_{live_session}" if cache else None
    if path is not None and (cached := load_truths(path, key)) is not None:
        return cached
    live = open_session(fmt, data, live_session)
    if kind == "data":
        truths = truth_from_data(
            live, scan_idx, open_session(fmt, data, map_session), live_stack.bev, config, progress
        )
    elif is_pasted(data):  # real scans with pasted objects (mapdiag paste-changes)
        truths = truths_pasted(
            data, fmt, map_session, live_session, scan_idx, live_stack.bev, config
        )
    else:
        from toolkit.sim import load_true_poses, load_truth, load_world

        world, world_truth = load_world(data), load_truth(data)
        utime, true_poses = load_true_poses(data, live_session)
        pose_of = dict(zip(utime.tolist(), true_poses))
        truths = []
        for i in scan_idx:
            scan = live[int(i)]
            truths.append(
                truth_exact(
                    scan,
                    world_truth,
                    world,
                    map_session,
                    live_session,
                    live_stack.bev,
                    config,
                    true_pose=pose_of.get(scan.stamp),
                    scan_index=int(i),
                )
            )
    if path is not None:
        save_truths(path, truths, key)
        record_entry(path.parent, path.name)
    return truths


def score_detection(
    detection: Detection,
    truths: Sequence[CellTruth],
    *,
    stacks: PreprocessResult | None = None,
    oracle_truths: Sequence[CellTruth] | None = None,
    config: ScoreConfig | None = None,
) -> dict[str, Any]:
    """Cell-, region- and point-level scores of one detection, with baselines.

    Args:
        detection: maps and queries of ``B`` live images.
        truths: their ``B`` ground truths (exact or data).
        stacks: needed for point-level figures (it reopens the live scans).
        oracle_truths: data truths whose height differences are the geometric oracle's
            scores (default: ``truths`` when they are data truths).
    """
    config = config or ScoreConfig()
    if len(truths) != len(detection.maps):
        raise ConfigError(f"{len(truths)} truths for {len(detection.maps)} change maps")
    cell, cell_all = cell_levels(detection.maps, truths, [(config.cells, "all"), ("all", "all")])
    region = region_scores(detection, truths, config.truth.cr_percent)
    rng = np.random.default_rng(config.seed)
    random = cell_level(random_scores(detection.maps.shape, rng), truths, cells=config.cells)
    out: dict[str, Any] = {
        "localizer_top1": detection.meta.get("localizer_accuracy", {}).get("top1"),
        "images": len(truths),
        "cell": _cell_dict(cell),
        "cell_all": _cell_dict(cell_all),
        "region": region,
        "random": _cell_dict(random),
    }
    oracle_src = oracle_truths
    if oracle_src is None and truths and truths[0].source == "data":
        oracle_src = truths
    if oracle_src is not None:
        oracle_maps = np.stack([oracle_scores(t) for t in oracle_src])
        out["oracle"] = _cell_dict(cell_level(oracle_maps, truths, cells=config.cells))
    if stacks is not None:
        out["point"] = _point_scores(detection, truths, stacks)
    return out


def region_scores(
    detection: Detection, truths: Sequence[CellTruth], cr_percent: float
) -> dict[str, float]:
    """Region level (seed 001): every query made is a sample, scored by its failure value and
    labelled changed when its evidence region's changed / occupied ratio exceeds CR."""
    size = detection.maps.shape[1:]
    r = region_level(
        detection.values,
        detection.windows,
        detection.mode,  # type: ignore[arg-type]
        (int(size[0]), int(size[1])),
        truths,
        cr_percent,
        active=detection.active,
    )
    return {
        "ap": r.ap,
        "ap51": r.interp_ap,
        "positive_rate": r.positive_rate,
        "windows": r.windows,
        "positives": r.positives,
        "cr_percent": r.cr_percent,
    }


def _cell_dict(scores: Any) -> dict[str, float]:
    return {
        "map": scores.mean_ap,
        "map51": scores.mean_interp_ap,
        "positive_rate": scores.mean_positive_rate,
        "images_scored": scores.images_scored,
        "images_rejected": scores.images_rejected,
    }


def _point_scores(
    detection: Detection, truths: Sequence[CellTruth], stacks: PreprocessResult
) -> dict[str, float]:
    """Point-level figures of a detection (exact truth only; see :func:`point_scores`)."""
    live_name = detection.meta["live_session"]
    map_name = detection.meta.get("map_session", stacks.map_session)
    return point_scores(detection.maps, detection.image_ids, truths, stacks, map_name, live_name)


def point_scores(
    maps: np.ndarray,
    image_ids: np.ndarray,
    truths: Sequence[CellTruth],
    stacks: PreprocessResult,
    map_session: str,
    live_session: str,
) -> dict[str, float]:
    """Point-level figures of change maps ``[B, H, W]`` of live stack images ``image_ids``
    against the simulator's per-point truth, flagging each map's top cells at its truth's
    changed/occupied share; ``static_flagged`` is what the same flags do to static points
    (the bar: ``changed_found`` above it). Empty for data truth or unlabelled scans."""
    if not truths or truths[0].source != "exact":
        return {}
    from toolkit.sim import load_truth

    data, fmt = stacks.source
    live = open_session(fmt, data, live_session)
    stack = stacks.stacks[live_session]
    scans = [live[int(stack.scan_index[i])] for i in image_ids]
    if is_pasted(data):
        labels = [point_changed(data, s) for s in scans]
    elif any(s.labels is None for s in scans):
        return {}
    else:
        world_truth = load_truth(data)
        labels = [world_truth.is_changed(s.labels, map_session, live_session) for s in scans]  # type: ignore[arg-type]
    assert stack.bev is not None
    pts = point_level(maps, scans, labels, stack.bev, flag_rates=truth_flag_rates(truths))
    return {
        "changed_found": pts.changed_found,
        "static_kept": pts.static_kept,
        "static_flagged": 1.0 - pts.static_kept,
        "flagged_fraction": pts.flagged_fraction,
        "changed_points": pts.changed_points,
        "static_points": pts.static_points,
    }


def nothing_to_score(truths: Sequence[CellTruth]) -> str | None:
    """Why every AP against ``truths`` is undefined (no scoreable image holds a changed
    cell), in words for a one-line message; None when there is something to score."""
    accepted = [t for t in truths if t.accepted]
    if not truths:
        return "there are no live images"
    if not accepted:
        return f"none of its {len(truths)} live images registered to the map"
    if any(t.changed.any() for t in accepted):
        return None
    kept = "" if len(accepted) == len(truths) else f" ({len(accepted)} of {len(truths)} scored)"
    return f"no changed cell in any of its live images{kept}"


def render_scores(title: str, scores: dict[str, Any]) -> str:
    """A few lines: every AP beside its positive rate (the random baseline's expected AP)."""
    c, r = scores["cell"], scores["region"]
    top1 = scores.get("localizer_top1")
    asked = "no localizer (a peer)" if top1 is None else f"localizer top-1 {top1:.3f}"
    lines = [
        title,
        f"  {asked} on {scores['images']} live images",
        f"  cell   mAP {c['map']:.3f}  mAP51 {c['map51']:.3f}  (positive rate "
        f"{c['positive_rate']:.3f}; random mAP {scores['random']['map']:.3f})",
        f"  region AP  {r['ap']:.3f}  AP51 {r['ap51']:.3f}  (positive rate "
        f"{r['positive_rate']:.3f}, {r['windows']} windows)",
    ]
    if "oracle" in scores:
        lines.append(f"  oracle cell mAP {scores['oracle']['map']:.3f} (height differencing)")
    if scores.get("point"):
        p = scores["point"]
        lines.append(
            f"  points: changed found {p['changed_found']:.3f}, static kept "
            f"{p['static_kept']:.3f} (flagging {p['flagged_fraction']:.3f} of occupied cells)"
        )
    return "\n".join(lines)
