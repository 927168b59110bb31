"""Figures for reports and notebooks (matplotlib's object API: no global pyplot state).

Every function returns the :class:`matplotlib.figure.Figure` and, given ``path``, also writes
it as PNG atomically, so a notebook shows it and a pipeline saves it with the same call.
BEV images are drawn in the convention of :mod:`toolkit.image.bev` (forward up, left left).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from scipy.ndimage import maximum_filter

from toolkit.core.io import atomic_path


def save(fig: Figure, path: str | Path | None, dpi: int = 110) -> Figure:
    if path is not None:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format="png")
    return fig


def _overlay(ax: Any, image: np.ndarray, scores: np.ndarray | None, title: str) -> None:
    """A BEV image in grey with ``scores`` (any resolution over the same window) as a
    translucent heat layer, or a boolean truth grid as red cells."""
    ax.imshow(image, cmap="gray_r", vmin=0, vmax=1, interpolation="nearest")
    extent = (-0.5, image.shape[1] - 0.5, image.shape[0] - 0.5, -0.5)
    if scores is not None and np.asarray(scores).dtype == bool:
        # Truth: changed cells in red, grown by one cell so sparse LiDAR cells stay visible.
        grown = maximum_filter(np.asarray(scores), size=3)
        ax.imshow(
            np.ma.masked_where(~grown, np.zeros(grown.shape)),  # 0 is red in "autumn"
            cmap="autumn",
            vmin=0,
            vmax=1,
            extent=extent,
            interpolation="nearest",
        )
    elif scores is not None:
        s = np.asarray(scores, dtype=float)
        lo, hi = np.nanpercentile(s, 1), np.nanpercentile(s, 99.5)
        norm = np.clip((s - lo) / max(hi - lo, 1e-9), 0, 1)
        ax.imshow(norm, cmap="inferno", alpha=0.55, extent=extent, interpolation="nearest")
    ax.set_title(title, fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])


def plot_change_examples(
    rows: Sequence[Mapping[str, Any]], path: str | Path | None = None
) -> Figure:
    """One row per live image: the image, then each named change map or truth over it.

    Args:
        rows: dicts with ``"image"`` (``[H, W]`` in ``[0, 1]``), ``"title"`` and ``"panels"``:
            an ordered mapping of panel title -> float score map or bool truth grid (any
            resolution covering the same window).
    """
    n_cols = 1 + max(len(r["panels"]) for r in rows)
    fig = Figure(figsize=(2.3 * n_cols, 2.4 * len(rows)))
    axes = fig.subplots(len(rows), n_cols, squeeze=False)
    for r, row in enumerate(rows):
        _overlay(axes[r, 0], row["image"], None, row.get("title", "live image"))
        for c, (name, grid) in enumerate(row["panels"].items(), start=1):
            _overlay(axes[r, c], row["image"], grid, name)
        for c in range(1 + len(row["panels"]), n_cols):
            axes[r, c].axis("off")
    fig.tight_layout()
    return save(fig, path)


def _finish(
    fig: Figure, ax: Any, xlabel: str, ylabel: str, title: str, path: str | Path | None
) -> Figure:
    """The house style of a line plot: labels, small title and legend, light grid; saved."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return save(fig, path)


def plot_pr_curves(
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    title: str = "",
    positive_rate: float | None = None,
    path: str | Path | None = None,
) -> Figure:
    """Precision-recall curves ``{label: (precision, recall)}``, the random level dashed."""
    fig = Figure(figsize=(4.2, 3.6))
    ax = fig.subplots()
    for label, (precision, recall) in curves.items():
        ax.plot(recall, precision, label=label, linewidth=1.4)
    if positive_rate is not None:
        ax.axhline(positive_rate, color="grey", linestyle="--", linewidth=1, label="random")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    return _finish(fig, ax, "recall", "precision", title, path)


def plot_series(
    x: Sequence[float],
    series: Mapping[str, Sequence[float]],
    *,
    xlabel: str,
    ylabel: str,
    title: str = "",
    baseline: Mapping[str, Sequence[float]] | None = None,
    path: str | Path | None = None,
) -> Figure:
    """Lines ``{label: y}`` over ``x`` (sweeps, budget curves); baselines dashed."""
    fig = Figure(figsize=(4.6, 3.4))
    ax = fig.subplots()
    for label, y in series.items():
        ax.plot(x, y, marker="o", markersize=3, label=label)
    for label, y in (baseline or {}).items():
        ax.plot(x, y, linestyle="--", color="grey", label=label)
    return _finish(fig, ax, xlabel, ylabel, title, path)


def plot_curves(
    curves: Mapping[str, tuple[Sequence[float], Sequence[float]]],
    *,
    xlabel: str,
    ylabel: str,
    title: str = "",
    path: str | Path | None = None,
) -> Figure:
    """Lines ``{label: (x, y)}`` with their own x values (e.g. queries used vs mAP)."""
    fig = Figure(figsize=(4.6, 3.4))
    ax = fig.subplots()
    for label, (x, y) in curves.items():
        ax.plot(x, y, marker="o", markersize=3, label=label)
    return _finish(fig, ax, xlabel, ylabel, title, path)


def plot_image_grid(
    images: Sequence[np.ndarray], titles: Sequence[str], path: str | Path | None = None
) -> Figure:
    """Images side by side (e.g. a live image, its map neighbour, occlusion heatmaps)."""
    fig = Figure(figsize=(2.4 * len(images), 2.5))
    axes = fig.subplots(1, len(images), squeeze=False)[0]
    for ax, img, title in zip(axes, images, titles):
        ax.imshow(img, cmap="gray_r" if img.ndim == 2 else None, interpolation="nearest")
        ax.set_title(title, fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    return save(fig, path)
