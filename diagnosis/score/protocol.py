"""A scoring protocol that cannot be gamed: every score beside random and beside the best
detector that needs no localizer, each ratio with a paired-bootstrap 95% interval over images.

What a diagnosis is worth is what it adds over a trivial detector (issue 10): on the cells the
project scores (occupied in the live scan or the map), ranking by live-image emptiness already
beats random by 2-3x, so ``x random`` alone flatters. :func:`score_maps` therefore reports,
per change *side* (``all``; ``added``, the changes the live scan shows; ``removed``, those only
the map shows: :func:`toolkit.score.metrics.scored_cells`):

* cell mAP, its random baseline (the mean positive rate) and ``x random`` with its interval;
* the best no-localizer baseline on these very images (:mod:`diagnosis.evidence.baselines`, the one
  with the highest mAP, a choice that can only flatter the baselines) and ``x baseline``;

and at region level (windows labelled changed above CR) the AP beside random and beside the
best baseline's window means, likewise. Intervals resample images (:mod:`toolkit.score.bootstrap`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from diagnosis.evidence.baselines import window_means
from toolkit.core.config import param
from toolkit.image.masks import MaskMode
from toolkit.score.ap import average_precision
from toolkit.score.bootstrap import format_interval, pooled_ap_ratio, ratio_of_means
from toolkit.score.metrics import CellScores, ChangeSide, cell_levels, region_level
from toolkit.truth.cells import CellTruth

SIDES: tuple[ChangeSide, ...] = ("all", "added", "removed")


@dataclass(frozen=True)
class ProtocolConfig:
    resamples: int = param(1000, "bootstrap resamples of the images")
    seed: int = param(0, "seed of the bootstrap")
    cr_percent: float = param(30.0, "region level: changed above this % of occupied cells (CR)")


@dataclass
class Baselines:
    """The no-localizer baselines of ``B`` images: per side, name -> per-image cell AP ``[B]``;
    for a window layout, name -> window means ``[B, M]``."""

    cell_ap: dict[str, dict[str, np.ndarray]]
    maps: dict[str, np.ndarray]

    def best(self, side: str) -> tuple[str, np.ndarray]:
        scores = self.cell_ap[side]
        name = max(
            scores, key=lambda k: np.nanmean(scores[k]) if np.isfinite(scores[k]).any() else -1
        )
        return name, scores[name]


def side_scores(maps: np.ndarray, truths: Sequence[CellTruth]) -> dict[str, CellScores]:
    """Occupied-cell scores of change maps ``[B, H, W]`` per side, each image sorted once."""
    scores = cell_levels(maps, truths, [("occupied", side) for side in SIDES])
    return dict(zip(SIDES, scores, strict=True))


def baselines_for(maps: Mapping[str, np.ndarray], truths: Sequence[CellTruth]) -> Baselines:
    """Per-image cell APs of every baseline map ``[B, H, W]`` (``baseline_maps``) per side."""
    per_map = {k: side_scores(m, truths) for k, m in maps.items()}
    cell = {str(side): {k: per_map[k][side].ap for k in maps} for side in SIDES}
    return Baselines(cell, dict(maps))


def score_maps(
    maps: np.ndarray,
    truths: Sequence[CellTruth],
    baselines: Baselines,
    *,
    values: np.ndarray | None = None,
    windows: np.ndarray | None = None,
    mode: MaskMode = "keep",
    config: ProtocolConfig | None = None,
) -> dict[str, Any]:
    """The protocol's figures for change maps ``[B, H, W]`` (and window ``values [B, M]`` on
    ``windows [B, M, 4]``) against ``truths``; see the module docstring."""
    config = config or ProtocolConfig()
    r, sd = config.resamples, config.seed
    out: dict[str, Any] = {"cell": {}}
    for side, s in side_scores(maps, truths).items():
        name, base_ap = baselines.best(side)
        keep = np.isfinite(s.ap)
        out["cell"][side] = {
            "map": s.mean_ap,
            "random": s.mean_positive_rate,
            "images": s.images_scored,
            "x_random": ratio_of_means(s.ap, s.positive_rate, resamples=r, seed=sd).to_dict(),
            "baseline": name,
            "baseline_map": float(np.nanmean(base_ap[keep])) if keep.any() else float("nan"),
            "x_baseline": ratio_of_means(s.ap, base_ap, resamples=r, seed=sd).to_dict(),
        }
    if values is not None and windows is not None:
        out["region"] = region_figures(values, windows, mode, truths, baselines, config)
    return out


def region_figures(
    values: np.ndarray,
    windows: np.ndarray,
    mode: MaskMode,
    truths: Sequence[CellTruth],
    baselines: Baselines,
    config: ProtocolConfig,
) -> dict[str, Any]:
    """Region AP of window ``values`` beside random and the best baseline's window means."""
    size = next(iter(baselines.maps.values())).shape[1:]
    region = region_level(
        values, windows, mode, (int(size[0]), int(size[1])), truths, config.cr_percent
    )
    labels, use = region.labels, region.scored
    y = labels[use]
    if not y.any():
        return {"ap": float("nan"), "random": region.positive_rate}
    r, sd = config.resamples, config.seed
    candidates = {k: window_means(m, windows, mode) for k, m in baselines.maps.items()}
    candidate_ap = {k: average_precision(c[use], y) for k, c in candidates.items()}
    best = max(candidate_ap, key=candidate_ap.__getitem__)
    return {
        "ap": region.ap,
        "random": region.positive_rate,
        "windows": region.windows,
        "positives": region.positives,
        "x_random": pooled_ap_ratio(values, labels, use=use, resamples=r, seed=sd).to_dict(),
        "baseline": best,
        "baseline_ap": candidate_ap[best],
        "x_baseline": pooled_ap_ratio(
            values, labels, candidates[best], use, resamples=r, seed=sd
        ).to_dict(),
    }


def render_protocol(title: str, figures: Mapping[str, Any]) -> str:
    """One line per side and one for regions: score, x random [interval], x best baseline."""

    lines = [title]
    for side, c in figures["cell"].items():
        lines.append(
            f"  cell {side:<8} mAP {c['map']:.3f} (random {c['random']:.4f}) x random "
            f"{format_interval(c['x_random'])}; best baseline {c['baseline']} {c['baseline_map']:.3f}, "
            f"x baseline {format_interval(c['x_baseline'])}"
        )
    if "region" in figures and "x_random" in figures["region"]:
        r = figures["region"]
        lines.append(
            f"  region        AP {r['ap']:.3f} (random {r['random']:.3f}) x random "
            f"{format_interval(r['x_random'])}; best baseline {r['baseline']} {r['baseline_ap']:.3f}, "
            f"x baseline {format_interval(r['x_baseline'])}"
        )
    return "\n".join(lines)
