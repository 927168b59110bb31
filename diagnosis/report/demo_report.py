"""The demo's ``report.html`` (rendering only: every number comes from :class:`DemoMetrics`).

:func:`write_demo_report` is the list of its sections, one small builder each (a builder
returns None for a section the run has nothing for); the figures they embed are drawn by
:mod:`diagnosis.report.demo_figures`.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from diagnosis.demo_results import DemoMetrics
from diagnosis.report.demo_figures import (
    LOCALIZERS,
    example_figure,
    pr_figure,
    recall_figures,
    sweep_figures,
)
from diagnosis.report.detection_report import multimap_truth_text, preset_section, study_section
from diagnosis.score.experiments import PairResult, season_label
from toolkit.image.preprocess import PreprocessResult
from toolkit.render.report import Report, Section, Table, write_report


def _f(x: Any) -> str:
    return "n/a" if x is None or (isinstance(x, float) and x != x) else f"{x:.3f}"


RESULTS_HEADER = [
    "pair",
    "localizer",
    "top-1",
    "cell mAP",
    "random",
    "x random",
    "region AP",
    "random",
    "x random",
    "oracle mAP",
]


def results_rows(metrics: DemoMetrics, truth: str = "exact") -> list[list[str]]:
    """One row per (pair, localizer): top-1, cell mAP, region AP, each beside its baseline."""
    rows = []
    for pair, by_loc in metrics.pairs.items():
        for loc, by_truth in by_loc.items():
            s = by_truth.get(truth)
            if s is None:
                continue
            c, r = s["cell"], s["region"]
            rows.append(
                [
                    pair,
                    loc,
                    _f(s["localizer_top1"]),
                    _f(c["map"]),
                    _f(c["positive_rate"]),
                    _f(c["map"] / c["positive_rate"]) if c["positive_rate"] else "n/a",
                    _f(r["ap"]),
                    _f(r["positive_rate"]),
                    _f(r["ap"] / r["positive_rate"]) if r["positive_rate"] else "n/a",
                    _f(s.get("oracle", {}).get("map")),
                ]
            )
    return rows


def summary_text(metrics: DemoMetrics) -> str:
    """The end-of-run table (also in the README): results per pair on the run's truth (exact
    on a simulated world, registration-based on a real dataset)."""
    widths = [8, 11, 6, 9, 7, 9, 10, 7, 9, 11]
    lines = ["".join(f"{h:>{w}}" for h, w in zip(RESULTS_HEADER, widths))]
    for row in results_rows(metrics, metrics.truth):
        lines.append("".join(f"{v:>{w}}" for v, w in zip(row, widths)))
    return "\n".join(lines)


@dataclass(frozen=True)
class ReportInputs:
    """What the sections draw from: the typed metrics, the pairs (change maps and truths for
    the figures), the image stacks, the figure folder and the world's own picture."""

    metrics: DemoMetrics
    pairs: list[PairResult]
    stacks: PreprocessResult
    figs: Path
    world_png: Path


def _results_section(r: ReportInputs) -> Section:
    truth = r.metrics.truth
    against = (
        "the exact truth of the synthetic world"
        if truth == "exact"
        else "the registration-based truth (a real dataset: no exact truth)"
    )
    return Section(
        "Results",
        text=[
            f"Change detection with masked queries (WFM, seed 001) against {against}. "
            "Every AP stands beside its positive rate, the AP of "
            "random scores; 'oracle' is direct height differencing after registration, "
            "which needs the fine map the method avoids (n/a on the pairs the registration "
            "truth was not made for: the demo's --detail-pairs)."
        ],
        tables=[Table(RESULTS_HEADER, results_rows(r.metrics, truth), f"{truth} truth")],
    )


def _presets_section(r: ReportInputs) -> Section:
    return preset_section(r.metrics.presets)


def _world_section(r: ReportInputs) -> Section:
    world, info = r.figs / "world.png", r.metrics.world
    if r.world_png.exists():
        shutil.copyfile(r.world_png, world)
    return Section(
        "The world",
        text=[
            f"{info.size} world, seed {info.seed}: NCLT-dated seasons "
            "(WI 2012-01-22 map season, SP, SU, AU); red objects differ from the map."
            if info.simulated
            else f"dataset {info.data} (NCLT layout), no simulator truth."
        ],
        figures=[world] if world.exists() else [],
    )


def _realism_section(r: ReportInputs) -> Section:
    header = ["scans", "sensor", "n", "points/scan", "occupied (cpu)", "occupied (wide)",
              "median range [m]"]  # fmt: skip
    body = [
        [
            s.name,
            s.sensor,
            str(s.scans),
            f"{s.points_per_scan:,.0f}",
            f"{100 * s.occupancy['cpu']:.2f}%",
            f"{100 * s.occupancy['wide']:.2f}%",
            f"{s.median_range_m:.1f}",
        ]
        for s in r.metrics.realism
    ]
    figure = r.figs / "realism.png"
    return Section(
        "Realism",
        text=[
            "The scans beside real ones at the same MNTH preset (cpu: 128 px at 0.6 m, "
            "band 0.5-1.5 m): points per scan, the fraction of occupied pixels, ranges "
            "(benchmarks/bench_realism.py for the full table and its targets)."
        ],
        tables=[Table(header, body, "simulated sessions and real scans")],
        figures=[figure] if figure.exists() else [],
    )


def _localization_tables(loc: dict[str, Any]) -> list[Table]:
    tables = []
    if loc.get("classifier"):
        tables.append(
            Table(
                ["query set", "images", "top-1", "top-5", "top-1 far from edges"],
                [
                    [k, int(v["n"]), _f(v["top1"]), _f(v["top5"]), _f(v["top1_far"])]
                    for k, v in loc["classifier"].items()
                ],
                "classifier place accuracy; 'far': more than 5 m from any place-cell edge",
            )
        )
    rows = []
    for qset, results in loc.get("recall", {}).items():
        for res in results:
            rec = res["recall"]
            rows.append(
                [qset, res["name"]]
                + [_f(rec[k][0]) if k in rec else "n/a" for k in ("2", "5", "10", "25")]
                + [_f(rec["5"][4]) if "5" in rec else "n/a"]
            )
    if rows:
        protocol = next(iter(loc["recall"].values()))[0]["protocol"]
        tables.append(
            Table(
                ["queries", "method", "R@1 2 m", "R@1 5 m", "R@1 10 m", "R@1 25 m", "R@5 5 m"],
                rows,
                f"protocol: queries without a database image within the radius "
                f"{'counted' if protocol['count_queries_without_positive'] else 'left out'}; "
                f"exclusion: {protocol['exclusion']}",
            )
        )
    if loc.get("descriptor_epochs"):
        tables.append(descriptor_curve_table(loc["descriptor_epochs"]))
    if loc.get("refinement"):
        tables.append(
            Table(
                ["queries", "scans", "t before [m]", "rot before [deg]", "t after", "rot after"],
                [
                    [
                        k,
                        int(v["n"]),
                        _f(v["t_before_m"]),
                        _f(v["r_before_deg"]),
                        _f(v["t_after_m"]),
                        _f(v["r_after_deg"]),
                    ]
                    for k, v in loc["refinement"].items()
                ],
                "coarse pose (top-1 neighbour) vs. after registration (medians)",
            )
        )
    return tables


def descriptor_curve_table(rows: list[dict[str, float]]) -> Table:
    """The descriptor's recall@1 (5 m) per epoch: the validation split that selects the
    checkpoint, then (``monitor_every``) the held-out map traversal and each query season."""
    monitored = [k for k in rows[0] if k.startswith("r1 ")]
    return Table(
        ["epoch", "loss", "val R@1 (selects)"] + [k[3:] for k in monitored],
        [
            [int(r["epoch"]) + 1, _f(r.get("total", float("nan"))), _f(r["val_recall1"])]
            + [_f(r[k]) for k in monitored]
            for r in rows
        ],
        "descriptor training, recall@1 at 5 m per epoch: the map season's validation split "
        "chooses the checkpoint; the held-out traversal and the query seasons are shown for "
        "information only (every 8th image) and never select",
    )


def _localization_section(r: ReportInputs) -> Section:
    loc = r.metrics.localization
    text = [
        "Classifier top-1 and retrieval recall on the held-out traversal of the map "
        "season and on the other seasons; the diagnosis can be no better than this."
    ]
    tables, figures = _localization_tables(loc), recall_figures(loc, r.figs)
    tall = loc.get("tall_band")
    if tall:
        text.append(
            "Then the localization descriptor: the same scans rasterised up to "
            f"{tall['z_max_m']:g} m instead of the change band "
            "(0.5-1.5 m), its own descriptor trained there on the map season "
            f"(preset {tall['preset']}; the polar one resamples the image about the sensor "
            "and pools over azimuth, so a turned query gives the same descriptor), beside Scan "
            "Context and raw BEV of the same stacks: the tables captioned 'tall band'. Seen through "
            "the change band alone, walls and trunks end at 1.5 m and every learned "
            "descriptor trails Scan Context, which keeps every height."
        )
        tables += [
            Table(t.header, t.rows, f"tall band: {t.caption}") for t in _localization_tables(tall)
        ]
        figures += recall_figures(tall, r.figs, label="tall band")
    return Section("Localization", text=text, tables=tables, figures=figures)


def _slug(pair: PairResult) -> str:
    return pair.name.replace("->", "-")


def _examples_section(r: ReportInputs) -> Section:
    paths = [example_figure(r.stacks, p, r.figs / f"examples_{_slug(p)}.png") for p in r.pairs]
    return Section(
        "Change maps beside the truth",
        text=[
            "Live BEV images (grey) with each localizer's change map, the exact truth and "
            "the registration-based truth overlaid (brighter = more change)."
        ],
        figures=[p for p in paths if p is not None],
    )


def _pr_section(r: ReportInputs) -> Section:
    truth = r.metrics.truth
    paths = [pr_figure(p, truth, r.figs / f"pr_{_slug(p)}.png") for p in r.pairs]
    return Section("Precision-recall (cell level)", figures=[p for p in paths if p is not None])


def _study_section(r: ReportInputs) -> Section | None:
    return study_section(r.metrics.study, r.figs) if r.metrics.study else None


def _registration_section(r: ReportInputs) -> Section:
    agreement = Table(
        ["pair", "images", "rejected", "precision", "recall", "F1", "chance F1"],
        [
            [
                pair,
                str(int(a["images"])),
                str(int(a["images_rejected"])),
                _f(a["precision"]),
                _f(a["recall"]),
                _f(a["f1"]),
                _f(a["chance_f1"]),
            ]
            for pair, a in r.metrics.truth_agreement.items()
        ],
        "registration truth vs exact truth",
    )
    scored = Table(RESULTS_HEADER, results_rows(r.metrics, "data"), "scored on registration truth")
    return Section(
        "Registration-based truth",
        text=[
            "Changed cells of the registration-based truth against the exact truth, pooled "
            "over the images whose registration passed the fitness check; chance: random "
            "flags at the same rate. Then the diagnosis scored on the registration truth. "
            "Made for the demo's --detail-pairs only (its ICP costs ~10 s a pair here)."
        ],
        tables=[agreement, scored],
    )


def _sweeps_section(r: ReportInputs) -> Section:
    return Section(
        "Sweeps and relevance feedback",
        text=[
            "Mask size MS and the truth's height threshold TH (seed 001 Fig. 5); queries "
            "made vs mAP for the relevance-feedback strategies (seed 000 Fig. 7), on "
            f"{', '.join(r.metrics.sweeps) or 'no pair'} (the demo's --detail-pairs)."
        ],
        figures=sweep_figures(r.metrics.sweeps, r.figs),
    )


def _comparison_section(r: ReportInputs) -> Section:
    rows = [
        [
            pair,
            loc,
            _f(v[loc]["top1"]),
            _f(v[loc]["cell_map"]),
            _f(v[loc]["region_ap"]),
            _f(v["map_rank_correlation"]),
        ]
        for pair, v in r.metrics.comparison.items()
        for loc in LOCALIZERS
    ]
    header = ["pair", "localizer", "top-1", "cell mAP", "region AP", "map rank corr."]
    caption = "same live images; rank correlation of the two change maps per image"
    return Section("Classifier vs retrieval", tables=[Table(header, rows, caption)])


def _multimap_section(r: ReportInputs) -> Section | None:
    mm = r.metrics.multimap
    if not mm:
        return None
    return Section(
        "Multi-map mutual diagnosis",
        text=[
            f"One classifier per season, queried with {mm['query_set']}; a map is "
            "flagged where it fails while the others localize (seed 001 II).",
            multimap_truth_text(mm),
        ],
        preformatted=[mm["text"]],
    )


def _maintenance_section(r: ReportInputs) -> Section | None:
    if not r.metrics.maintenance:
        return None
    from diagnosis.update.report import maintenance_section

    return maintenance_section(r.metrics.maintenance, r.figs)


def _run_section(r: ReportInputs) -> Section:
    seconds = [[k, f"{v:.1f}"] for k, v in r.metrics.seconds.items()]
    return Section(
        "Run",
        tables=[Table(["stage", "seconds"], seconds)],
        preformatted=[summary_text(r.metrics)],
    )


#: The report, section by section (in page order).
SECTIONS: tuple[Callable[[ReportInputs], Section | None], ...] = (
    _results_section,
    _presets_section,
    _world_section,
    _realism_section,
    _localization_section,
    _examples_section,
    _pr_section,
    _study_section,
    _registration_section,
    _sweeps_section,
    _comparison_section,
    _multimap_section,
    _maintenance_section,
    _run_section,
)


def write_demo_report(
    out: Path,
    stacks: PreprocessResult,
    pairs: list[PairResult],
    metrics: DemoMetrics,
    data: Path,
) -> Path:
    """Figures into ``out/figures`` and the self-contained ``out/report.html`` of the demo
    that ran on the dataset root ``data``."""
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    inputs = ReportInputs(metrics, pairs, stacks, figs, Path(data) / "sim" / "world.png")
    sections = [s for build in SECTIONS if (s := build(inputs)) is not None]
    labels = ", ".join(season_label(p.live_session) for p in pairs)
    report = Report("mapdiag demo report", sections, f"season pairs ending in {labels}")
    return write_report(out / "report.html", report)
