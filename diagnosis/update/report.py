"""Rendering the map-maintenance results (from their ``to_dict`` form): table, figure, section.

Every number shown comes from :meth:`MaintenanceResult.to_dict`, so the demo report, the
notebook and ``metrics.json`` agree.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from toolkit.render.plotting import save
from toolkit.render.report import Section, Table

METHODS = ("diagnosis", "random", "uniform")
TABLE_HEADER = [
    "pair", "localizer", "metric", "survey", "images", "no update", "all", "diagnosis",
    "random", "uniform", "recovered", "diag - random [95%]", "diag - uniform [95%]",
]  # fmt: skip


def _f(x: Any) -> str:
    return "n/a" if x is None or x != x else f"{x:.3f}"


def _gain(g: Sequence[float] | None) -> str:
    return "n/a" if not g else f"{g[0]:+.3f} [{g[1]:+.3f}, {g[2]:+.3f}]"


def table_rows(results: Mapping[str, Sequence[Mapping[str, Any]]]) -> list[list[str]]:
    """One row per (pair, localizer, survey fraction)."""
    rows = []
    for pair, by_loc in results.items():
        for r in by_loc:
            for row in r["rows"]:
                rows.append(
                    [
                        pair,
                        r["localizer"],
                        r["metric"],
                        f"{100 * row['survey_fraction']:.0f}%",
                        str(round(row["survey_fraction"] * r["update_images"])),
                        _f(r["none"]),
                        _f(r["all"]),
                        *(_f(row.get(m)) for m in METHODS),
                        _f(row.get("recovery")),
                        _gain(row.get("gain_vs_random")),
                        _gain(row.get("gain_vs_uniform")),
                    ]
                )
    return rows


def plot_budget_curves(
    by_loc: Sequence[Mapping[str, Any]], title: str, path: str | Path | None = None
) -> Figure:
    """Budget vs accuracy on the evaluation half, one panel per localizer."""
    fig = Figure(figsize=(4.2 * len(by_loc), 3.4))
    axes = fig.subplots(1, len(by_loc), squeeze=False)[0]
    for ax, r in zip(axes, by_loc):
        survey_fractions = [100 * row["survey_fraction"] for row in r["rows"]]
        for m in METHODS:
            ys = [row.get(m) for row in r["rows"]]
            if all(y is not None for y in ys):
                ax.plot(survey_fractions, ys, marker="o", markersize=3, label=m)
        ax.axhline(r["all"], color="k", ls="--", lw=0.8, label="all (ceiling)")
        ax.axhline(r["none"], color="grey", ls=":", lw=0.8, label="no update")
        ax.set(
            xlabel="survey fraction [% of the update half]",
            ylabel=r["metric"],
            title=f"{r['localizer']}",
        )
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save(fig, path)


def maintenance_section(
    results: Mapping[str, Sequence[Mapping[str, Any]]], figures: Path
) -> Section:
    """The report's map-maintenance section; figures go to ``figures``."""
    paths = []
    for pair, by_loc in results.items():
        slug = pair.replace("->", "_")
        path = figures / f"maintenance_{slug}.png"
        plot_budget_curves(by_loc, pair, path)
        paths.append(path)
    return Section(
        "Map maintenance",
        text=[
            "The new season is driven twice: its first traversal is the update half (what "
            "may be re-surveyed and trained on), its second the evaluation half (never seen "
            "by the selection or the update). A survey fraction buys that fraction of the update "
            "half: 'diagnosis' spends it on the images where the map's localizer fails, "
            "ranked by their own failure and their place's evidence (the localizer's own "
            "failures, multi-map inconsistency with earlier maps, change-map mass), 'random' "
            "draws images (mean of several draws), 'uniform' spaces them "
            "evenly; 'all' uses every update image (the ceiling). The classifier is "
            "fine-tuned on a replay of its map data plus the selected images; the retrieval "
            "database gains their descriptors. 'recovered' is the share of all's gain "
            "(after minus before) that diagnosis reaches; gains are paired-bootstrap 95% "
            f"intervals over evaluation images. Pairs: {', '.join(results) or 'none'}.",
        ],
        tables=[Table(TABLE_HEADER, table_rows(results), "evaluation half of each new season")],
        figures=paths,
        anchor="maintenance",
    )
