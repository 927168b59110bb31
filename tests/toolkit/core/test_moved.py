"""Old module paths keep importing after the stage sub-packages (issue 16), with a warning."""

from __future__ import annotations

import importlib
import sys

import pytest

from toolkit.core.moved import MOVED


@pytest.mark.parametrize("old", sorted(MOVED))
def test_every_old_path_is_the_new_module_and_warns(old: str) -> None:
    sys.modules.pop(old, None)
    with pytest.warns(DeprecationWarning, match=f"{old} moved to {MOVED[old]}"):
        module = importlib.import_module(old)
    assert module is importlib.import_module(MOVED[old])


def test_from_import_of_an_old_path() -> None:
    sys.modules.pop("toolkit.metrics", None)
    with pytest.warns(DeprecationWarning):
        from toolkit.metrics import cell_level  # type: ignore[import-not-found]
    from toolkit.score.metrics import cell_level as new

    assert cell_level is new


def test_modules_that_became_packages_keep_their_names() -> None:
    from diagnosis.evidence import EVIDENCE
    from diagnosis.evidence.registry import EVIDENCE as registry
    from diagnosis.localizer import Localizer
    from diagnosis.localizer.protocol import Localizer as protocol

    assert EVIDENCE is registry and Localizer is protocol


def test_an_unknown_name_is_still_an_import_error() -> None:
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("toolkit.no_such_module")
