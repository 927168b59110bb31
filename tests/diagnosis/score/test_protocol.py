from __future__ import annotations

import numpy as np
import pytest

from diagnosis.score.protocol import ProtocolConfig, baselines_for, render_protocol, score_maps
from tests.fixtures.truth import truth


def _truths(n: int = 6) -> list:
    out = []
    for k in range(n):
        live = np.zeros((8, 8), bool)
        live[:, :4] = True  # the live scan holds the left half
        changed = np.zeros((8, 8), bool)
        changed[k % 8, 1] = True  # one added cell per image
        mapped = np.zeros((8, 8), bool)
        mapped[7 - k % 8, 6] = True  # one removed cell (map only)
        changed[7 - k % 8, 6] = True
        out.append(truth(changed, live, map_occupied=mapped))
    return out


def test_a_perfect_map_beats_random_and_every_baseline() -> None:
    truths = _truths()
    perfect = np.stack([t.changed.astype(float) for t in truths])
    flat = np.zeros_like(perfect)
    base = baselines_for(
        {"flat": flat, "left": np.stack([t.live_occupied * 1.0 for t in truths])}, truths
    )
    windows = np.array([[[0, 0, 4, 4], [4, 4, 4, 4], [0, 4, 4, 4], [4, 0, 4, 4]]] * len(truths))
    values = np.array([[0.0, 1.0, 1.0, 0.0]] * len(truths))
    fig = score_maps(perfect, truths, base, values=values, windows=windows,
                     config=ProtocolConfig(resamples=50, cr_percent=10))  # fmt: skip
    for side in ("all", "added", "removed"):
        c = fig["cell"][side]
        assert c["map"] == pytest.approx(1.0)
        assert c["x_random"]["value"] == pytest.approx(1.0 / c["random"])
        assert c["x_baseline"]["low"] >= 1.0
    # removed changes are ranked among the live-empty cells: 1 of 32 per image
    assert fig["cell"]["removed"]["random"] == pytest.approx(1 / 32)
    assert fig["cell"]["added"]["random"] == pytest.approx(1 / 32)
    assert "region" in fig and fig["region"]["ap"] >= fig["region"]["random"]
    text = render_protocol("t", fig)
    assert "x baseline" in text and text.count("\n") == 4


def test_best_baseline_is_chosen_on_the_images() -> None:
    truths = _truths()
    good = np.stack([t.changed.astype(float) for t in truths])
    base = baselines_for({"good": good, "zero": np.zeros_like(good)}, truths)
    assert base.best("all")[0] == "good"
    fig = score_maps(good, truths, base, config=ProtocolConfig(resamples=20))
    assert fig["cell"]["all"]["x_baseline"]["value"] == pytest.approx(1.0)
