"""The season table on the tiny world: every query set and method, intervals, the yaw sweep."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from diagnosis.localizer.season_table import paired_gains, render_table, season_table


@pytest.fixture(scope="module")
def tiny_descriptor(tiny_stacks: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from retrieval.train import descriptor_config, train_descriptor

    config = descriptor_config(
        "recipe",
        train={"epochs": 1, "batch_size": 16, "device": "cpu", "threads": 1},
        model={"width": 8, "dim": 32, "disc_width": 8},
        mining={"hard_negatives": 3},
    )
    run = tmp_path_factory.mktemp("tiny-descriptor")
    return train_descriptor(tiny_stacks, run, config, progress=False).best_path


def test_every_set_and_method_with_intervals_and_yaws(
    tiny_stacks: Path, tiny_descriptor: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cache: dict[str, object] = {}
    table = season_table(
        tiny_stacks, tiny_descriptor, yaws_deg=[0.0, 180.0], every=6,
        baseline_cache=cache, index_dir=tmp_path / "index", json_path=str(tmp_path / "t.json"),
    )  # fmt: skip
    assert set(table) == {"0", "180"}
    sets = table["0"]
    assert len(sets) == 4 and next(iter(sets)).endswith("held-out")
    for methods in sets.values():
        assert set(methods) == {"descriptor", "raw BEV", "Scan Context"}
        for m in methods.values():
            r = m["recall"]
            assert r["low"] <= r["value"] <= r["high"]
            assert r["value"] == pytest.approx(100 * np.mean(m["hits"]))
    # Scan Context searches every column shift: a query turned by 180 deg (30 of 60 sectors
    # exactly) answers as it did unturned
    for name in sets:
        assert table["180"][name]["Scan Context"]["hits"] == sets[name]["Scan Context"]["hits"]
    assert len(cache) == 8 and (tmp_path / "t.json").exists()
    print(render_table(table))
    assert "descriptor - Scan Context" in capsys.readouterr().out
    # the paired gain is the difference of the recalls, its interval around it
    for methods in sets.values():
        for m, g in paired_gains(methods).items():
            want = methods["descriptor"]["recall"]["value"] - methods[m]["recall"]["value"]
            assert g["value"] == pytest.approx(want)
            assert g["low"] <= g["value"] <= g["high"]


def test_each_checkpoint_of_a_run_gets_its_own_index(tmp_path: Path) -> None:
    """best keeps ``index/<session>``; last (or any other) its own folder, so evaluating both
    at once no longer replaces one's index under the other."""
    from diagnosis.localizer.season_table import default_index_dir

    run = tmp_path / "run"
    assert default_index_dir(run / "best.safetensors", "S") == run / "index" / "S"
    assert default_index_dir(run / "last.safetensors", "S") == run / "index" / "last" / "S"
    assert default_index_dir(run / "best.safetensors", "S") != default_index_dir(
        run / "epoch3.safetensors", "S"
    )


def test_paired_gains_known_answer() -> None:
    """Four queries, the descriptor finds one more than raw BEV: +25 points; a method scored on
    other queries (another count) is not paired."""
    methods = {
        "descriptor": {"hits": [True, True, False, False]},
        "raw BEV": {"hits": [True, False, False, False]},
        "other": {"hits": [True]},
    }
    gains = paired_gains(methods)
    assert set(gains) == {"raw BEV"}
    assert gains["raw BEV"]["value"] == pytest.approx(25.0)
    assert paired_gains({"raw BEV": {"hits": [True]}}) == {}
