"""The maintenance experiment's bookkeeping: its arms, their serialized form, its config."""

from __future__ import annotations

import numpy as np
import pytest

from diagnosis.update.experiment import Arm, MaintenanceConfig, _arm_plan


def test_an_arm_survives_its_dict_form() -> None:
    arm = Arm("random", 0.2, 1, images=7, places=3, hits=np.array([True, False, True, True]))
    d = arm.to_dict()
    assert d["hits"] == "1011"
    back = Arm.from_dict(d)
    assert back.hits.tolist() == [True, False, True, True] and back.accuracy == 0.75
    assert (back.method, back.survey_fraction, back.draw, back.images, back.places) == (
        "random",
        0.2,
        1,
        7,
        3,
    )


def test_the_plan_has_one_arm_per_method_and_budget_and_draws_for_random() -> None:
    cfg = MaintenanceConfig(
        survey_fractions=(0.1, 0.2), methods=("diagnosis", "random"), random_draws=3
    )
    plan = _arm_plan(cfg)
    # none + all, then per budget: diagnosis once and random 3 times -> 2 + 2 * 4
    assert len(plan) == 10 and plan[:2] == [("none", 0.0, 0), ("all", 1.0, 0)]
    assert [p for p in plan if p[0] == "random" and p[1] == 0.2] == [
        ("random", 0.2, 0), ("random", 0.2, 1), ("random", 0.2, 2)
    ]  # fmt: skip


def test_a_config_without_draws_is_refused() -> None:
    with pytest.raises(ValueError, match="random_draws >= 1"):
        MaintenanceConfig(random_draws=0)
