"""lazy_attributes: a package's public names resolve on first use and list in dir()."""

from __future__ import annotations

import os.path

import pytest

from toolkit.core.exports import lazy_attributes


def test_public_names_resolve_to_their_modules_and_others_raise() -> None:
    getattr_, dir_ = lazy_attributes("pkg", {"join": "os.path", "sqrt": "math"})
    assert getattr_("join") is os.path.join
    assert getattr_("sqrt")(9.0) == 3.0
    assert dir_() == ["join", "sqrt"]
    with pytest.raises(AttributeError, match="module 'pkg' has no attribute 'path'"):
        getattr_("path")  # defined in os, but not public here


def test_the_toolkit_packages_list_only_names_they_can_import() -> None:
    import toolkit.sim

    for name in dir(toolkit.sim):
        if not name.startswith("_"):
            assert getattr(toolkit.sim, name) is not None
