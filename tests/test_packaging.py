"""The package metadata setuptools builds from ``pyproject.toml``."""

from __future__ import annotations

import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_pyproject_builds_without_deprecation_warnings() -> None:
    """Regression: ``pip install`` warned that ``project.license`` as a TOML table is
    deprecated (the SPDX string form needs setuptools >= 77, which the build requires)."""
    from setuptools.config.pyprojecttoml import apply_configuration
    from setuptools.dist import Distribution

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        dist = apply_configuration(Distribution(), ROOT / "pyproject.toml")
    assert dist.metadata.license_expression == "MIT"


def _locked() -> dict[str, str]:
    """``requirements.lock`` as name -> exact version (names normalised as pip does)."""
    import re

    out = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        name, sep, version = line.partition("==")
        assert sep, f"requirements.lock: {line!r} is not pinned with =="
        out[re.sub(r"[-_.]+", "-", name).lower()] = version
    return out


def test_every_requirement_is_locked_inside_its_range() -> None:
    """Regression: the dev tools came from >= ranges, so a fresh machine got a newer mypy and
    hypothesis than the last green run and `make test` failed. Every runtime and dev
    requirement is pinned in the lock file, inside the range pyproject.toml states."""
    import re

    import tomllib
    from packaging.requirements import Requirement

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    requirements = [*project["dependencies"], *project["optional-dependencies"]["dev"]]
    locked = _locked()
    for text in requirements:
        req = Requirement(text)
        name = re.sub(r"[-_.]+", "-", req.name).lower()
        assert name in locked, f"{req.name} is not in requirements.lock"
        assert req.specifier.contains(locked[name]), (req.name, locked[name], str(req.specifier))


def test_setup_installs_the_locked_torch_pair() -> None:
    """The set-up installs torch and torchvision by name (the local copy); the lock agrees."""
    setup = (ROOT / "scripts" / "setup.sh").read_text()
    locked = _locked()
    assert f"torch=={locked['torch']} torchvision=={locked['torchvision']}" in setup
    assert "-c requirements.lock" in setup
