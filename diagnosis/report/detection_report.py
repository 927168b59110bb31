"""The change-detection sections of the demo report: the default evidence beside seed 001's
literal settings under the protocol (intervals, the best no-localizer baseline), the study of
why masked queries fail, and the multi-map flags scored against the truth."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from diagnosis.evidence.study import plot_localizability, plot_window_study
from toolkit.render.report import Section, Table
from toolkit.score.bootstrap import format_interval

if TYPE_CHECKING:
    from diagnosis.demo_results import PairStudy

PRESET_HEADER = [
    "pair",
    "localizer",
    "preset",
    "cell mAP",
    "x random [95%]",
    "x best baseline [95%]",
    "added x baseline",
    "removed x baseline",
    "region AP",
    "x random [95%]",
    "x baseline [95%]",
]


def _num(x: Any) -> str:
    return "n/a" if x is None or x != x else f"{x:.3f}"


def preset_rows(presets: Mapping[str, Any]) -> list[list[str]]:
    """One row per (pair, localizer, preset) from the demo's ``metrics["presets"]``."""
    rows = []
    for pair, by_loc in presets.items():
        for loc, by_preset in by_loc.items():
            for preset, f in by_preset.items():
                c, r = f["cell"], f.get("region", {})
                rows.append(
                    [
                        pair,
                        loc,
                        preset,
                        _num(c["all"]["map"]),
                        format_interval(c["all"]["x_random"]),
                        f"{format_interval(c['all']['x_baseline'])} ({c['all']['baseline']})",
                        format_interval(c["added"]["x_baseline"]),
                        format_interval(c["removed"]["x_baseline"]),
                        _num(r.get("ap")),
                        format_interval(r.get("x_random")),
                        f"{format_interval(r.get('x_baseline'))} ({r.get('baseline', '-')})",
                    ]
                )
    return rows


def _paper_pairs(presets: Mapping[str, Any]) -> str:
    """The pairs whose rows hold the paper preset, in words."""
    pairs = [p for p, by in presets.items() if any("paper" in v for v in by.values())]
    return ", ".join(pairs) if pairs else "no pair"


def preset_section(presets: Mapping[str, Any]) -> Section:
    """The protocol's table of the demo's ``metrics.presets``."""
    return Section(
        "Change detection: the default evidence beside the paper's",
        text=[
            "default: the localizer's own features of the live image against its map twin "
            "(the map image nearest the live pose, moved into the live frame; "
            "diagnosis.evidence.registry twin-features), plus the seen-through evidence: map "
            "twins occupied where the live sensor saw free space (diagnosis.evidence.visibility). "
            "learned: a change network trained on the map season alone scores each cell "
            "instead (the demo's joint network reads the live image with its map twins and what "
            "each sensor saw free; diagnosis.evidence.learn_change), plus the same seen-through "
            "evidence. It reads the images themselves, not a localizer's features, so its rows "
            "are the same for both localizers. "
            "paper: seed 001 literally (erased windows, "
            "1/sum(1/r) rank fusion, the entropy bonus), on "
            f"{_paper_pairs(presets)} (the demo's --detail-pairs; "
            "benchmarks/bench_change_detection.py runs every pair). Each ratio has its paired-bootstrap "
            "95% interval over the live images. 'best baseline' is the best detector that "
            "uses the live image alone (emptiness, sparsity, range, height; "
            "diagnosis.evidence.baselines), chosen on these very images. 'added' ranks the cells the "
            "live scan occupies, 'removed' the cells it leaves empty (objects gone since the "
            "map: only the map can show them). dufomap: the ray-casting peer, no localizer "
            "(both sessions' raw scans and poses; the table below sets it beside the default "
            "evidence, with the time per live image of each)."
        ],
        tables=[Table(PRESET_HEADER, preset_rows(presets), "protocol")]
        + ([Table(PEER_HEADER, peers, PEER_CAPTION)] if (peers := peer_rows(presets)) else []),
    )


PEER_HEADER = [
    "pair",
    "DUFOMap setting",
    "s / image: DUFOMap",
    "classifier",
    "retrieval",
    "classifier / DUFOMap: cell [95%]",
    "added",
    "removed",
    "retrieval / DUFOMap: cell [95%]",
    "added",
    "removed",
]
PEER_CAPTION = (
    "the ray-casting peer: DUFOMap (diagnosis.change.dufomap; both sessions' raw scans and "
    "poses integrated, points seen through flagged: live = added, map = removed) on the same "
    "cells, its protocol row above ('dufomap'). Here the default evidence's mean cell AP over "
    "DUFOMap's per side, paired-bootstrap 95% interval (above 1: the localizer's evidence "
    "wins), and wall time per live image (DUFOMap: integration, segmentation, rasterisation "
    "over the pair; mapdiag: the default evidence's detection of 16 images)"
)


def _seconds(x: Any) -> str:
    return "n/a" if x is None or x != x else f"{x:.2f}"


def peer_rows(presets: Mapping[str, Any]) -> list[list[str]]:
    """One row per (pair, DUFOMap setting) from ``metrics["presets"][pair]["dufomap"]``."""
    rows = []
    for pair, by_loc in presets.items():
        for setting, f in by_loc.get("dufomap", {}).items():
            cfg, ref = f.get("setting", {}), f.get("reference_seconds_per_image", {})
            described = (
                f"{setting}: {cfg.get('resolution_m')} m voxels, every "
                f"{cfg.get('map_every')}/{cfg.get('live_every')} map/live scan"
            )
            row = [pair, described, _seconds(f.get("seconds_per_image"))]
            row += [_seconds(ref.get(loc)) for loc in ("classifier", "retrieval")]
            for loc in ("classifier", "retrieval"):
                vs = f.get("versus", {}).get(loc, {})
                row += [format_interval(vs.get(side)) for side in ("all", "added", "removed")]
            rows.append(row)
    return rows


def study_section(studies: Mapping[str, Mapping[str, PairStudy]], figs: Path) -> Section:
    """Scatter plots and localizability curves of :func:`diagnosis.score.experiments.pair_study`."""
    paths: list[Path] = []
    rows = []
    for pair, per_loc in studies.items():
        slug = pair.replace("->", "-")
        for loc, s in per_loc.items():
            scatter, curves = (
                figs / f"study_{slug}_{loc}.png",
                figs / f"localizable_{slug}_{loc}.png",
            )
            plot_window_study(s.study, f"{pair}, {loc}: per window", scatter)
            plot_localizability(s.localizability, f"{pair}, {loc}", curves)
            paths += [scatter, curves]
            c = s.correlations
            keys = ("failure_vs_changed_ratio", "failure_vs_occupancy", "failure_vs_twin_failure")
            rows.append([pair, loc] + [f"{c[k]:+.2f}" for k in keys])
    return Section(
        "Why masked queries fail",
        text=[
            "Per window (32 windows of 50 px, keep): the seeds' failure value against the "
            "window's changed ratio, its occupied share and the same window's failure on the "
            "map twin (Spearman correlations in the table). Then how often windows localize at "
            "rank 1, nearly unchanged ones (changed ratio < 5%) against changed ones (> CR), "
            "per mask side and mode. Notebook 04 walks through the same study."
        ],
        tables=[
            Table(
                ["pair", "localizer", "vs changed ratio", "vs occupancy", "vs map twin"],
                rows,
                "Spearman correlation of the live window's failure",
            )
        ],
        figures=paths,
    )


def multimap_truth_text(mm: Mapping[str, Any]) -> str:
    """One line: the multi-map inconsistency's AP against each map's exact change amount."""
    t = mm.get("truth_scores")
    if not t:
        return ""
    return (
        f"Against the truth ({t['pairs']} place x map pairs of the other seasons; changed = "
        f"change amount above the median, {t['median_amount_m2']:.1f} m^2 of objects in the "
        f"band): inconsistency AP {_num(t['ap'])} (positive rate {_num(t['positive_rate'])}), "
        f"Spearman {_num(t['spearman'])} with the amount, flagged pairs changed "
        f"{_num(t['flagged_precision'])}."
    )
