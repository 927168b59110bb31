"""The demo's figures and ``report.html`` (rendering only: every number comes from metrics)."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np

from diagnosis.score.experiments import PairResult, plot_strategy_curves, season_label
from diagnosis.score.scoring import ScoreConfig
from toolkit.image.preprocess import PreprocessResult
from toolkit.render.plotting import plot_change_examples, plot_pr_curves, plot_series
from toolkit.render.report import Report, Section, Table, write_report
from toolkit.score.metrics import cell_pr_curve, oracle_scores

LOCALIZERS = ("classifier", "retrieval")


def _f(x: Any) -> str:
    return "n/a" if x is None or (isinstance(x, float) and x != x) else f"{x:.3f}"


def results_rows(metrics: dict[str, Any], truth: str = "exact") -> list[list[str]]:
    """One row per (pair, localizer): top-1, cell mAP, region AP, each beside its baseline."""
    rows = []
    for pair, by_loc in metrics["pairs"].items():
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


def summary_text(metrics: dict[str, Any]) -> str:
    """The end-of-run table (also in the README): results per pair on the run's truth (exact
    on a simulated world, registration-based on a real dataset)."""
    widths = [8, 11, 6, 9, 7, 9, 10, 7, 9, 11]
    lines = ["".join(f"{h:>{w}}" for h, w in zip(RESULTS_HEADER, widths))]
    for row in results_rows(metrics, metrics.get("truth", "exact")):
        lines.append("".join(f"{v:>{w}}" for v, w in zip(row, widths)))
    return "\n".join(lines)


def _examples(stacks: PreprocessResult, pair: PairResult, path: Path, n: int = 3) -> Path | None:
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


def _pr_figure(pair: PairResult, truth: str, path: Path) -> Path | None:
    if truth not in pair.truths or not pair.detections:
        return None
    rate = next(iter(pair.scores.values()))[truth]["cell"]["positive_rate"]  # the tables' random
    plot_pr_curves(pr_curves(pair, truth), f"{pair.name}: cell level vs {truth} truth", rate, path)
    return path


def _sweep_figures(metrics: dict[str, Any], figs: Path) -> list[Path]:
    out = []
    sweeps = metrics["sweeps"]
    for loc in LOCALIZERS:
        rows = {p: s["ms"].get(loc) for p, s in sweeps.items() if s["ms"].get(loc)}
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
        th = {p: s["th"].get(loc) for p, s in sweeps.items() if s["th"].get(loc)}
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
        curves = s["strategies"].get("classifier")
        if not curves:
            continue
        path = figs / f"strategies_{pair.replace('->', '-')}.png"
        title = f"{pair}: relevance feedback, classifier (seed 000 Fig. 7)"
        out.append(plot_strategy_curves(curves, title, path))
    return out


def _recall_figures(metrics: dict[str, Any], figs: Path) -> list[Path]:
    out = []
    for qset, results in metrics["localization"].get("recall", {}).items():
        radius = "5"
        series = {r["name"]: r["recall"][radius] for r in results if radius in r["recall"]}
        if not series:
            continue
        n = list(range(1, len(next(iter(series.values()))) + 1))
        path = figs / f"recall_{qset.replace(' ', '_')}.png"
        plot_series(
            n,
            {k: [100 * v for v in vals] for k, vals in series.items()},
            xlabel="N",
            ylabel="recall@N within 5 m [%]",
            title=f"queries: {qset}",
            path=path,
        )
        out.append(path)
    return out


def _localization_tables(metrics: dict[str, Any]) -> list[Table]:
    loc = metrics["localization"]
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
        for r in results:
            rec = r["recall"]
            rows.append(
                [qset, r["name"]]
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


def _realism_table(rows: list[dict[str, Any]]) -> Table:
    header = ["scans", "sensor", "n", "points/scan", "occupied (cpu)", "occupied (wide)",
              "median range [m]"]  # fmt: skip
    body = [
        [
            r["name"],
            r["sensor"],
            str(r["scans"]),
            f"{r['points_per_scan']:,.0f}",
            f"{100 * r['occupancy']['cpu']:.2f}%",
            f"{100 * r['occupancy']['wide']:.2f}%",
            f"{r['median_range_m']:.1f}",
        ]
        for r in rows
    ]
    return Table(header, body, "simulated sessions and real scans")


def write_demo_report(
    out: Path,
    stacks: PreprocessResult,
    pairs: list[PairResult],
    metrics: dict[str, Any],
    config: Any,
    seconds: dict[str, float],
    studies: dict[str, Any] | None = None,
) -> Path:
    """Figures into ``out/figures`` and the self-contained ``out/report.html``."""
    from diagnosis.report.detection_report import multimap_truth_text, preset_section, study_section

    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    world_png = Path(config.data or out / "data") / "sim" / "world.png"
    world = figs / "world.png"
    if world_png.exists():
        shutil.copyfile(world_png, world)
    truth = metrics.get("truth", "exact")
    against = (
        "the exact truth of the synthetic world"
        if truth == "exact"
        else "the registration-based truth (a real dataset: no exact truth)"
    )
    info = metrics.get("world", {})
    sections = [
        Section(
            "Results",
            text=[
                f"Change detection with masked queries (WFM, seed 001) against {against}. "
                "Every AP stands beside its positive rate, the AP of "
                "random scores; 'oracle' is direct height differencing after registration, "
                "which needs the fine map the method avoids."
            ],
            tables=[Table(RESULTS_HEADER, results_rows(metrics, truth), f"{truth} truth")],
        ),
        preset_section(metrics),
        Section(
            "The world",
            text=[
                f"{info.get('size')} world, seed {info.get('seed')}: NCLT-dated seasons "
                "(WI 2012-01-22 map season, SP, SU, AU); red objects differ from the map."
                if info.get("simulated", True)
                else f"dataset {info.get('data')} (NCLT layout), no simulator truth."
            ],
            figures=[world] if world.exists() else [],
        ),
        Section(
            "Realism",
            text=[
                "The scans beside real ones at the same MNTH preset (cpu: 128 px at 0.6 m, "
                "band 0.5-1.5 m): points per scan, the fraction of occupied pixels, ranges "
                "(benchmarks/bench_realism.py for the full table and its targets)."
            ],
            tables=[_realism_table(metrics.get("realism") or [])],
            figures=[figs / "realism.png"] if (figs / "realism.png").exists() else [],
        ),
        Section(
            "Localization",
            text=[
                "Classifier top-1 and retrieval recall on the held-out traversal of the map "
                "season and on the other seasons; the diagnosis can be no better than this."
            ],
            tables=_localization_tables(metrics),
            figures=_recall_figures(metrics, figs),
        ),
    ]
    example_figs, pr_figs = [], []
    for pair in pairs:
        slug = pair.name.replace("->", "-")
        if (p := _examples(stacks, pair, figs / f"examples_{slug}.png")) is not None:
            example_figs.append(p)
        if (p := _pr_figure(pair, truth, figs / f"pr_{slug}.png")) is not None:
            pr_figs.append(p)
    sections += [
        Section(
            "Change maps beside the truth",
            text=[
                "Live BEV images (grey) with each localizer's change map, the exact truth and "
                "the registration-based truth overlaid (brighter = more change)."
            ],
            figures=example_figs,
        ),
        Section("Precision-recall (cell level)", figures=pr_figs),
        *([study_section(studies, figs)] if studies else []),
        Section(
            "Registration-based truth",
            text=[
                "Changed cells of the registration-based truth against the exact truth, pooled "
                "over the images whose registration passed the fitness check; chance: random "
                "flags at the same rate. Then the diagnosis scored on the registration truth."
            ],
            tables=[
                Table(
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
                        for pair, a in metrics.get("truth_agreement", {}).items()
                    ],
                    "registration truth vs exact truth",
                ),
                Table(
                    RESULTS_HEADER, results_rows(metrics, "data"), "scored on registration truth"
                ),
            ],
        ),
        Section(
            "Sweeps and relevance feedback",
            text=[
                "Mask size MS and the truth's height threshold TH (seed 001 Fig. 5); queries "
                "made vs mAP for the relevance-feedback strategies (seed 000 Fig. 7)."
            ],
            figures=_sweep_figures(metrics, figs),
        ),
        Section(
            "Classifier vs retrieval",
            tables=[
                Table(
                    ["pair", "localizer", "top-1", "cell mAP", "region AP", "map rank corr."],
                    [
                        [
                            pair,
                            loc,
                            _f(v[loc]["top1"]),
                            _f(v[loc]["cell_map"]),
                            _f(v[loc]["region_ap"]),
                            _f(v["map_rank_correlation"]),
                        ]
                        for pair, v in metrics["comparison"].items()
                        for loc in LOCALIZERS
                    ],
                    "same live images; rank correlation of the two change maps per image",
                )
            ],
        ),
    ]
    if metrics.get("multimap"):
        mm = metrics["multimap"]
        sections.append(
            Section(
                "Multi-map mutual diagnosis",
                text=[
                    f"One classifier per season, queried with {mm['query_set']}; a map is "
                    "flagged where it fails while the others localize (seed 001 II).",
                    multimap_truth_text(mm),
                ],
                preformatted=[mm["text"]],
            )
        )
    if metrics.get("maintenance"):
        from diagnosis.update.report import maintenance_section

        sections.append(maintenance_section(metrics["maintenance"], figs))
    sections.append(
        Section(
            "Run",
            tables=[Table(["stage", "seconds"], [[k, f"{v:.1f}"] for k, v in seconds.items()])],
            preformatted=[summary_text(metrics)],
        )
    )
    labels = ", ".join(season_label(p.live_session) for p in pairs)
    report = Report("mapdiag demo report", sections, f"season pairs ending in {labels}")
    return write_report(out / "report.html", report)
