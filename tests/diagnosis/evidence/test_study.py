from __future__ import annotations

import numpy as np
import torch

from diagnosis.evidence.engine import run_queries
from diagnosis.evidence.study import (
    localizability,
    plot_localizability,
    plot_window_study,
    study_correlations,
    window_study,
)
from tests.diagnosis.fakes import StaticFractionLocalizer, scene
from tests.fixtures.truth import truth


def _truth_of(image: torch.Tensor):
    changed = (image[0, 0] == 1.0).numpy()
    return truth(changed, (image[0, 0] > 0).numpy())


def test_window_study_on_a_localizer_that_fails_on_change(tmp_path) -> None:
    # The fake fails exactly where changed pixels dominate, so here (unlike the real
    # localizers) failure does track the changed ratio, and the twin (no change) never fails.
    loc = StaticFractionLocalizer()
    live, twin = scene(changed=(2, 2, 8, 8)), scene(changed=(0, 0, 0, 0))
    gen = torch.Generator().manual_seed(0)
    windows = torch.randint(0, 11, (1, 40, 2), generator=gen)
    windows = torch.cat([windows, torch.full((1, 40, 2), 5)], dim=2)
    q_live = run_queries(loc, live, np.array([0]), windows, "keep")
    q_twin = run_queries(loc, twin, np.array([0]), windows, "keep")
    s = window_study(q_live, q_twin, live, [_truth_of(live)])
    rho = study_correlations(s)
    assert rho["failure_vs_changed_ratio"] > 0.8
    assert (s.twin_rank == 1).all() and s.changed_ratio.max() == 1.0
    fig = plot_window_study(s, "fake", tmp_path / "study.png")
    assert (tmp_path / "study.png").exists() and len(fig.axes) == 3


def test_localizability_rows(tmp_path) -> None:
    loc = StaticFractionLocalizer()
    live = scene(changed=(0, 0, 8, 16))  # top half changed
    rows = localizability(loc, live, np.array([0]), [_truth_of(live)], sides=[4, 8], windows=30)
    assert [(r["mode"], r["side"]) for r in rows] == [
        ("keep", 4),
        ("keep", 8),
        ("erase", 4),
        ("erase", 8),
    ]
    keep4 = rows[0]
    assert keep4["unchanged_rank1"] == 1.0 and keep4["changed_rank1"] < 1.0
    plot_localizability(rows, "fake", tmp_path / "loc.png")
    assert (tmp_path / "loc.png").exists()
