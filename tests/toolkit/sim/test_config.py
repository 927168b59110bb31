"""SimConfig and the size presets."""

from __future__ import annotations

import pytest

from toolkit.core.config import from_dict
from toolkit.core.errors import ConfigError
from toolkit.sim import (
    SimConfig,
    sim_config,
)


class TestConfig:
    def test_presets_resolve_and_unknown_size_raises(self) -> None:
        assert sim_config("tiny").map_traversals == 3
        assert sim_config("small").map_traversals == 5
        with pytest.raises(ConfigError, match="unknown world size 'huge'"):
            sim_config("huge")

    def test_bad_values_name_the_field(self) -> None:
        with pytest.raises(
            ConfigError, match=r"SimConfig.change_rate must be in \[0, 1\] \(got 1.5\)"
        ):
            SimConfig(change_rate=1.5)
        with pytest.raises(ConfigError, match="traversal_gap_s"):
            SimConfig(traversal_gap_s=100.0)
        with pytest.raises(ConfigError, match="valid options"):
            from_dict(SimConfig, {"change_rat": 0.1})
