"""Whether a dataset root is a simulated world, and whether its writer finished.

``mapdiag simulate`` writes ``sim/config.json`` first and its completion marker last: the
run-folder manifest (``manifest.json`` of kind :data:`SIM_KIND` at the world's root, marked
complete by its commit) and/or ``sim/complete.json``. A world killed half-way holds some
sessions' scans and ground truth and would read as a smaller, valid dataset; every reader
refuses it instead (:func:`check_simulation_finished`, called by
:func:`toolkit.datasets.open_session`, ``list_sessions``, ``detect_format`` and ``open_nclt``).

Only the simulator's own marker files are looked at, never folder names: a folder without
``sim/config.json`` and without a simulated-world manifest is not a simulated world.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

from toolkit.core.errors import DatasetError

#: The run-folder kind the simulator's manifest carries (``toolkit.sim.pipeline.SIM_KIND``).
SIM_KIND = "simulated world"
MANIFEST = "manifest.json"
CONFIG = Path("sim") / "config.json"
COMPLETE = Path("sim") / "complete.json"

SimulationState = Literal["not simulated", "complete", "interrupted"]


def _manifest(folder: Path) -> dict[str, object] | None:
    """The root manifest when it is a simulated world's, else None; an unreadable manifest
    next to ``sim/config.json`` counts as an unfinished one (``{}``)."""
    path = folder / MANIFEST
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {} if (folder / CONFIG).is_file() else None
    if not isinstance(data, dict) or data.get("kind") != SIM_KIND:
        return None
    return data


def simulation_state(folder: str | Path) -> SimulationState:
    """``"not simulated"``, ``"complete"`` or ``"interrupted"`` for the dataset root ``folder``.

    A simulated-world manifest decides when there is one (its ``complete`` flag: the simulator
    marks it incomplete before it changes any file and complete after the last one). Without
    one, a folder holding ``sim/config.json`` is complete only when ``sim/complete.json``
    exists too (the marker the simulator writes last).
    """
    folder = Path(folder)
    manifest = _manifest(folder)
    if manifest is not None:
        return "complete" if manifest.get("complete") is True else "interrupted"
    if not (folder / CONFIG).is_file():
        return "not simulated"
    return "complete" if (folder / COMPLETE).is_file() else "interrupted"


def check_simulation_finished(folder: str | Path) -> None:
    """Raise :class:`DatasetError` when ``folder`` is a simulated world whose writer did not
    finish (killed, or still running)."""
    if simulation_state(folder) == "interrupted":
        raise DatasetError(
            f"{folder}: incomplete simulated world (no completion marker): the simulation was "
            "interrupted or is still running; run `mapdiag simulate` again (same options) to "
            "finish it"
        )
