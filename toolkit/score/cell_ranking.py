"""An image's change map read on the truth's cell grid, and its cells ranked by it.

A change map is made at the live image's pixels (0.6 m at the default preset); the truth
labels a finer grid (0.3 m, seed 000). :func:`resample` reads each cell's score from the
pixel under its centre, so every cell of one pixel ties with the others:
:func:`cells_descending` ranks the cells by sorting the pixels once (4x fewer items at the
defaults), the ranking :func:`toolkit.score.metrics.cell_levels` scores.
"""

from __future__ import annotations

import functools

import numpy as np

from toolkit.score.ap import descending


def resample(change_map: np.ndarray, size: int) -> np.ndarray:
    """Nearest resampling of ``[H, W]`` onto ``[size, size]`` over the same window: cell i
    takes pixel ``floor((i + 0.5) * H / size)`` (the pixel under its centre)."""
    h, w = change_map.shape
    rows, cols = _pixel_under(h, w, size)
    return np.asarray(change_map)[rows[:, None], cols[None, :]]


def _pixel_under(h: int, w: int, size: int) -> tuple[np.ndarray, np.ndarray]:
    """The pixel row of each cell row and the pixel column of each cell column."""
    centre = np.arange(size) + 0.5
    return (np.floor(centre * h / size).astype(np.int64),
            np.floor(centre * w / size).astype(np.int64))  # fmt: skip


@functools.lru_cache(maxsize=8)
def _cells_of_pixels(h: int, w: int, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cells of a ``[size, size]`` grid grouped by the ``[H, W]`` pixel :func:`resample`
    reads for them: flat cell ids in pixel order, each pixel's first position and its count."""
    rows, cols = _pixel_under(h, w, size)
    pixel = (rows[:, None] * w + cols[None, :]).ravel()
    cells = np.argsort(pixel, kind="stable")
    counts = np.bincount(pixel, minlength=h * w)
    starts = np.cumsum(counts) - counts
    return cells, starts, counts


def cells_descending(change_map: np.ndarray, size: int) -> np.ndarray:
    """int ``[size * size]``: every flat cell of :func:`resample` ``(change_map, size)`` in
    :func:`~toolkit.score.ap.descending` order of its score. The cells of one pixel share its
    score, so sorting the ``H x W`` pixels once ranks the cells (4x fewer items at the
    default 0.3 m cells under 0.6 m pixels); ties stay ties, which AP takes per block."""
    h, w = change_map.shape
    cells, starts, counts = _cells_of_pixels(h, w, size)
    pixels = descending(np.asarray(change_map).ravel())
    lengths = counts[pixels]
    offsets = np.cumsum(lengths) - lengths
    return cells[np.repeat(starts[pixels] - offsets, lengths) + np.arange(len(cells))]
