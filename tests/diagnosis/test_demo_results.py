"""diagnosis.demo_results: the typed results write ``metrics.json`` with the keys it always had."""

from __future__ import annotations

from typing import Any

from diagnosis.demo_results import DemoMetrics, PairStudy, PairSweeps, WorldRecord


def test_a_dataset_root_records_no_simulator_fields() -> None:
    world = WorldRecord("/data/nclt", simulated=False, size="tiny", seed=3, summary={"a": 1})
    assert world.to_dict() == {"data": "/data/nclt", "simulated": False}
    sim = WorldRecord("/w", simulated=True, size="tiny", seed=0)
    assert sim.to_dict() == {"data": "/w", "simulated": True, "size": "tiny", "seed": 0,
                             "summary": {}}  # fmt: skip


def test_metrics_keep_their_key_order_and_leave_the_window_study_out() -> None:
    study = PairStudy.of(
        {"study": object(), "correlations": {"failure_vs_occupancy": 0.5},
         "localizability": [{"mode": "keep", "side": 50.0}]}
    )  # fmt: skip
    fields: dict[str, Any] = {
        "world": WorldRecord("/w", simulated=False),
        "realism": [],
        "truth": "data",
        "localization": {},
        "pairs": {"WI->SP": {}},
        "presets": {},
        "study": {"WI->SP": {"classifier": study}},
        "sweeps": {"WI->SP": PairSweeps(ms={"classifier": [{"ms": 25}]})},
        "comparison": {},
        "truth_agreement": {},
        "multimap": None,
        "maintenance": None,
        "seconds": {"report": 0.5},
    }
    record = DemoMetrics(**fields).to_dict()
    assert list(record) == list(fields)
    assert record["study"] == {
        "WI->SP": {"classifier": {"correlations": {"failure_vs_occupancy": 0.5},
                                  "localizability": [{"mode": "keep", "side": 50.0}]}}
    }  # fmt: skip
    assert record["sweeps"] == {"WI->SP": {"ms": {"classifier": [{"ms": 25}]}, "th": {},
                                           "strategies": {}}}  # fmt: skip
    assert record["world"] == {"data": "/w", "simulated": False}
