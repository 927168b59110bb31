"""Fixtures of the localizer tests: small synthetic stacks (4 places), made once per module."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.synthetic import synthetic_stacks


@pytest.fixture(scope="module")
def stacks(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return synthetic_stacks(tmp_path_factory.mktemp("stacks"), per_place=10)
