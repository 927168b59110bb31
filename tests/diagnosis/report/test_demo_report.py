"""The demo report: one builder per section, each reading the typed metrics."""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

import diagnosis.report.demo_report as demo_report
from diagnosis.demo_results import DemoMetrics, PairSweeps, WorldRecord
from toolkit.image.preprocess import PreprocessResult
from toolkit.sim.realism import RealismStats


def _scores(cell_map: float, cell_rate: float) -> dict[str, Any]:
    return {
        "localizer_top1": 0.5,
        "cell": {"map": cell_map, "positive_rate": cell_rate},
        "region": {"ap": 0.4, "positive_rate": 0.0},
    }


def _metrics(**fields: Any) -> DemoMetrics:
    base: dict[str, Any] = {
        "world": WorldRecord("/data/world", simulated=True, size="tiny", seed=0),
        "realism": [],
        "truth": "exact",
        "localization": {},
        "pairs": {"WI->SP": {"classifier": {"exact": _scores(0.3, 0.1)}}},
        "presets": {},
        "study": {},
        "sweeps": {"WI->SP": PairSweeps()},
        "comparison": {},
        "truth_agreement": {},
        "multimap": None,
        "maintenance": None,
        "seconds": {"simulate": 1.5},
    }
    return DemoMetrics(**{**base, **fields})


def test_results_rows_put_each_ap_beside_random() -> None:
    # cell mAP 0.3 at a positive rate 0.1: 3x random; a region rate of 0 has no ratio.
    rows = demo_report.results_rows(_metrics())
    expected = ["WI->SP", "classifier", "0.500", "0.300", "0.100", "3.000", "0.400", "0.000"]
    assert rows == [[*expected, "n/a", "n/a"]]
    assert demo_report.results_rows(_metrics(), "data") == []  # no pair scored on it
    assert "WI->SP" in demo_report.summary_text(_metrics())


def test_realism_section_reads_the_typed_rows(tmp_path: Path) -> None:
    row = RealismStats("real (NCLT)", "HDL-32E", 12, 31234.4, {"cpu": 0.1234, "wide": 0.05},
                       {"cpu": 0.0, "wide": 0.0}, (), None, 14.56)  # fmt: skip
    r = demo_report.ReportInputs(_metrics(realism=[row]), [], _no_stacks(), tmp_path, tmp_path)
    section = demo_report._realism_section(r)
    assert section.tables[0].rows == [
        ["real (NCLT)", "HDL-32E", "12", "31,234", "12.34%", "5.00%", "14.6"]
    ]
    assert section.figures == []  # no realism.png drawn


def _no_stacks() -> PreprocessResult:
    return cast(PreprocessResult, None)  # no pair: the sections with figures of pairs are empty


def test_a_section_the_run_has_nothing_for_is_left_out(tmp_path: Path) -> None:
    metrics = _metrics(world=WorldRecord("/data/nclt", simulated=False))
    path = demo_report.write_demo_report(tmp_path, _no_stacks(), [], metrics, tmp_path / "data")
    page = path.read_text()
    for title in ("Results", "The world", "Realism", "Localization", "Run"):
        assert f"<h2>{title}</h2>" in page
    for title in ("Why masked queries fail", "Multi-map mutual diagnosis", "Map maintenance"):
        assert title not in page  # no study, multi-map or maintenance in this run
    assert "dataset /data/nclt (NCLT layout)" in page and "<td>simulate</td><td>1.5</td>" in page


def test_the_descriptor_curve_table_shows_every_epoch_and_monitored_set() -> None:
    rows = [
        {"epoch": 0.0, "total": 3.5, "val_recall1": 0.8, "r1 held-out": 0.9, "r1 2012-03-31": 0.7},
        {"epoch": 1.0, "total": 3.0, "val_recall1": 0.9, "r1 held-out": 0.95, "r1 2012-03-31": 0.8},
    ]
    table = demo_report.descriptor_curve_table(rows)
    assert table.header == ["epoch", "loss", "val R@1 (selects)", "held-out", "2012-03-31"]
    assert [r[0] for r in table.rows] == [1, 2] and len(table.rows[0]) == 5
    assert "never select" in table.caption
