"""Why masked queries fail: the per-window study behind the evidence kinds (issue 10).

Per window of a set of live images: the failure value the seeds read as change (``-log p``
plus the entropy bonus), the changed ratio the region truth labels it by, how much of the
window the live scan occupies, and the same window's failure on the map twin. If failure
meant change, the first two would correlate; they do not, while failure tracks emptiness and
the map twin's failure (:func:`window_study`, :func:`study_correlations`). Second, how often
an *unchanged* window localizes at all, per mask size and mode, beside the changed windows
(:func:`localizability`): an evidence that relies on unchanged windows localizing needs a
regime where they do and changed ones do not. The figures go into the report and notebook 04.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from matplotlib.figure import Figure
from scipy.stats import spearmanr

from diagnosis.change.fusion import FusionConfig, query_values
from diagnosis.change.wfm import WFMConfig, wfm_windows
from diagnosis.evidence.baselines import occupancy, window_means
from diagnosis.evidence.engine import QueryResults, run_queries
from diagnosis.localizer.protocol import Localizer
from toolkit.image.masks import MaskMode
from toolkit.render.plotting import save
from toolkit.score.metrics import region_ratios
from toolkit.truth.cells import CellTruth


@dataclass
class WindowStudy:
    """Flat ``[N]`` arrays over the windows of the study's images."""

    failure: np.ndarray
    twin_failure: np.ndarray
    changed_ratio: np.ndarray
    occupied: np.ndarray
    rank: np.ndarray
    twin_rank: np.ndarray


def window_study(
    live: QueryResults,
    twin: QueryResults,
    images: torch.Tensor,
    truths: Sequence[CellTruth],
    fusion: FusionConfig | None = None,
) -> WindowStudy:
    """The study's columns from the answers to the same windows on live images and twins."""
    fusion = fusion or FusionConfig(evidence="continuous", entropy_policy="bonus")
    size = (int(images.shape[-2]), int(images.shape[-1]))
    windows = live.windows.numpy()
    occ = window_means(occupancy(images).numpy(), windows, live.mode)
    return WindowStudy(
        failure=query_values(live, fusion)[0].numpy().ravel(),
        twin_failure=query_values(twin, fusion)[0].numpy().ravel(),
        changed_ratio=region_ratios(truths, windows, live.mode, size).ravel(),
        occupied=occ.ravel(),
        rank=live.ranks.numpy().ravel(),
        twin_rank=twin.ranks.numpy().ravel(),
    )


def study_correlations(study: WindowStudy) -> dict[str, float]:
    """Spearman correlations of the live failure with the changed ratio, the occupancy and
    the map twin's failure."""

    def rho(a: np.ndarray, b: np.ndarray) -> float:
        return float(spearmanr(a, b)[0]) if np.ptp(a) > 0 and np.ptp(b) > 0 else float("nan")

    return {
        "failure_vs_changed_ratio": rho(study.failure, study.changed_ratio),
        "failure_vs_occupancy": rho(study.failure, study.occupied),
        "failure_vs_twin_failure": rho(study.failure, study.twin_failure),
    }


def localizability(
    localizer: Localizer,
    images: torch.Tensor,
    targets: np.ndarray,
    truths: Sequence[CellTruth],
    sides: Sequence[int],
    modes: Sequence[MaskMode] = ("keep", "erase"),
    windows: int = 16,
    cr_percent: float = 30.0,
    image_ids: np.ndarray | None = None,
    unchanged_below: float = 0.05,
) -> list[dict[str, float | str]]:
    """Per (mode, mask side): the share of rank-1 answers among unchanged windows (changed
    ratio below ``unchanged_below``: a pedestrian or a seasonal crown is in most large
    windows) and among changed windows (changed ratio above CR)."""
    ids = np.arange(len(images)) if image_ids is None else np.asarray(image_ids)
    size = (int(images.shape[-2]), int(images.shape[-1]))
    rows: list[dict[str, float | str]] = []
    for mode in modes:
        for side in sides:
            cfg = WFMConfig(windows=windows, mask_side=int(side), mode=mode)
            win = wfm_windows(cfg, ids, *size)
            q = run_queries(localizer, images, targets, win, mode)
            ratio = region_ratios(truths, win.numpy(), mode, size)
            top = q.ranks.numpy() == 1
            unchanged, changed = ratio < unchanged_below, ratio > cr_percent / 100.0
            rows.append(
                {
                    "mode": str(mode),
                    "side": float(side),
                    "unchanged_rank1": float(top[unchanged].mean()) if unchanged.any() else np.nan,
                    "changed_rank1": float(top[changed].mean()) if changed.any() else np.nan,
                    "unchanged_windows": float(unchanged.sum()),
                    "changed_windows": float(changed.sum()),
                }
            )
    return rows


def plot_window_study(study: WindowStudy, title: str, path: str | Path | None = None) -> Figure:
    """Three scatter plots: failure against changed ratio, occupancy and the twin's failure."""
    fig = Figure(figsize=(11, 3.2))
    axes = fig.subplots(1, 3)
    rho = study_correlations(study)
    for ax, x, label, key in (
        (axes[0], study.changed_ratio, "changed / occupied cells", "failure_vs_changed_ratio"),
        (axes[1], study.occupied, "occupied share of the window", "failure_vs_occupancy"),
        (axes[2], study.twin_failure, "map twin's failure", "failure_vs_twin_failure"),
    ):
        ax.scatter(x, study.failure, s=3, alpha=0.35, color="#345")
        ax.set_xlabel(label, fontsize=8)
        ax.set_ylabel("live failure (-log p + entropy bonus)", fontsize=8)
        ax.set_title(f"Spearman {rho[key]:+.2f}", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.suptitle(title, fontsize=9)
    return save(fig, path)


def plot_localizability(
    rows: Sequence[dict[str, float | str]], title: str, path: str | Path | None = None
) -> Figure:
    """Rank-1 share of unchanged and changed windows against the mask side, per mode."""
    fig = Figure(figsize=(5.5, 3.2))
    ax = fig.subplots()
    for mode, style in (("keep", "-"), ("erase", "--")):
        sel = [r for r in rows if r["mode"] == mode]
        if not sel:
            continue
        x = [r["side"] for r in sel]
        ax.plot(
            x, [r["unchanged_rank1"] for r in sel], style, marker="o", label=f"{mode}: unchanged"
        )
        ax.plot(x, [r["changed_rank1"] for r in sel], style, marker="x", label=f"{mode}: changed")
    ax.set_xlabel("mask side [px]", fontsize=8)
    ax.set_ylabel("windows localized at rank 1", fontsize=8)
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=9)
    return save(fig, path)
