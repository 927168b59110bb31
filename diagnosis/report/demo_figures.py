"""The demo report's figures (each drawn from the numbers its table prints)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from diagnosis.demo_results import PairSweeps
from diagnosis.score.experiments import PairResult, plot_strategy_curves
from diagnosis.score.scoring import ScoreConfig
from toolkit.image.preprocess import PreprocessResult
from toolkit.render.plotting import plot_change_examples, plot_pr_curves, plot_series
from toolkit.score.metrics import cell_pr_curve, oracle_scores

LOCALIZERS = ("classifier", "retrieval")


def example_figure(
    stacks: PreprocessResult, pair: PairResult, path: Path, n: int = 3
) -> Path | None:
    """The ``n`` live images with the most change, each beside its change maps and truths."""
    exact = pair.truths.get("exact") or pair.truths.get("data")
    if not exact or not pair.detections:
        return None
    stack = stacks.stacks[pair.live_session]
    ratio = np.array([t.change_ratio for t in exact])
    picks = np.argsort(-ratio, kind="stable")[:n]
    rows = []
    for k in picks:
        panels: dict[str, np.ndarray] = {}
        for loc in LOCALIZERS:
            if loc in pair.detections:
                panels[f"{loc} change map"] = pair.detections[loc].maps[k]
        panels["exact truth" if "exact" in pair.truths else "registration truth"] = exact[k].changed
        if "data" in pair.truths and "exact" in pair.truths:
            panels["registration truth"] = pair.truths["data"][k].changed
        image_id = int(pair.image_ids[k])
        rows.append(
            {
                "image": stack.float_images([image_id])[0, 0],
                "title": f"{pair.name} live image {image_id}",
                "panels": panels,
            }
        )
    plot_change_examples(rows, path)
    return path


def pr_curves(pair: PairResult, truth: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each localizer's (and the oracle's) cell-level PR curve on ``truth``, over the cells
    the tables score (:class:`ScoreConfig`): the area under each is the cell mAP reported
    beside it (:func:`toolkit.score.metrics.cell_pr_curve`; pooling the images' cells was not)."""
    truths, cells = pair.truths[truth], ScoreConfig().cells
    curves = {
        loc: cell_pr_curve(det.maps, truths, cells=cells) for loc, det in pair.detections.items()
    }
    if "data" in pair.truths:
        oracle = np.stack([oracle_scores(t) for t in pair.truths["data"]])
        curves["oracle (height diff.)"] = cell_pr_curve(oracle, truths, cells=cells)
    return curves


def pr_figure(pair: PairResult, truth: str, path: Path) -> Path | None:
    """The PR curves of :func:`pr_curves` beside the tables' random (None: nothing to draw)."""
    if truth not in pair.truths or not pair.detections:
        return None
    rate = next(iter(pair.scores.values()))[truth]["cell"]["positive_rate"]  # the tables' random
    plot_pr_curves(pr_curves(pair, truth), f"{pair.name}: cell level vs {truth} truth", rate, path)
    return path


def sweep_figures(sweeps: Mapping[str, PairSweeps], figs: Path) -> list[Path]:
    """Per localizer the MS and TH sweeps (a curve per pair), per pair the strategies."""
    out = []
    for loc in LOCALIZERS:
        rows = {p: s.ms[loc] for p, s in sweeps.items() if s.ms.get(loc)}
        if rows:
            x = [r["ms"] for r in next(iter(rows.values()))]
            path = figs / f"ms_sweep_{loc}.png"
            plot_series(
                x,
                {f"{p} cell mAP": [r["cell_map"] for r in v] for p, v in rows.items()}
                | {f"{p} region AP": [r["region_ap"] for r in v] for p, v in rows.items()},
                xlabel="mask side MS [px at 128 px]",
                ylabel="AP (exact truth)",
                title=f"{loc}: mask size sweep (seed 001 Fig. 5)",
                path=path,
            )
            out.append(path)
        th = {p: s.th[loc] for p, s in sweeps.items() if s.th.get(loc)}
        if th:
            x = [r["th"] for r in next(iter(th.values()))]
            path = figs / f"th_sweep_{loc}.png"
            plot_series(
                x,
                {p: [r["cell_map"] for r in v] for p, v in th.items()},
                baseline={
                    f"{p} random": [r["cell_positive_rate"] for r in v] for p, v in th.items()
                },
                xlabel="TH [% of the normalised height]",
                ylabel="cell mAP (registration truth)",
                title=f"{loc}: truth threshold sweep",
                path=path,
            )
            out.append(path)
    for pair, s in sweeps.items():
        curves = s.strategies.get("classifier")
        if not curves:
            continue
        path = figs / f"strategies_{pair.replace('->', '-')}.png"
        title = f"{pair}: relevance feedback, classifier (seed 000 Fig. 7)"
        out.append(plot_strategy_curves(curves, title, path))
    return out


def recall_figures(localization: Mapping[str, Any], figs: Path, label: str = "") -> list[Path]:
    """Retrieval recall@N within 5 m, one figure per query set; a ``label`` (e.g. "tall band")
    goes into the titles and, spaces as underscores, before the file names."""
    prefix = f"{label.replace(' ', '_')}_" if label else ""
    out = []
    for qset, results in localization.get("recall", {}).items():
        radius = "5"
        series = {r["name"]: r["recall"][radius] for r in results if radius in r["recall"]}
        if not series:
            continue
        n = list(range(1, len(next(iter(series.values()))) + 1))
        path = figs / f"{prefix}recall_{qset.replace(' ', '_')}.png"
        plot_series(
            n,
            {k: [100 * v for v in vals] for k, vals in series.items()},
            xlabel="N",
            ylabel="recall@N within 5 m [%]",
            title=f"queries: {qset}{f' ({label})' if label else ''}",
            path=path,
        )
        out.append(path)
    return out
