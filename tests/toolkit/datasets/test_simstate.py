"""An interrupted simulated world is refused by every reader entry (issue 15); simulation_state
reads the simulator's own markers. Every fixture is a hand-made file or two in ``tmp_path``."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from diagnosis.cli import main
from tests.fixtures.datasets import (
    tiny_clouds,
    write_nclt,
)
from tests.fixtures.faults import NCLT_DATE
from toolkit.core.errors import DatasetError
from toolkit.datasets import detect_format, list_sessions, open_session, simulation_state
from toolkit.datasets.info import describe
from toolkit.datasets.nclt import open_nclt
from toolkit.image.preprocess import preprocess


# --------------------------------------------------------------------------- interrupted world
def sim_world(root: Path, *, complete: bool, manifest: dict[str, object] | None = None) -> Path:
    """An NCLT-layout folder carrying the simulator's markers: ``sim/config.json`` (written
    first), ``sim/complete.json`` (last) when ``complete``, and a root ``manifest.json``."""
    write_nclt(root, tiny_clouds())
    (root / "sim").mkdir()
    (root / "sim" / "config.json").write_text(json.dumps({"version": 3, "size": "tiny"}))
    if complete:
        (root / "sim" / "complete.json").write_text(json.dumps({"run": {}, "summary": {}}))
    if manifest is not None:
        (root / "manifest.json").write_text(json.dumps(manifest))
    return root


INTERRUPTED = r"incomplete simulated world .*interrupted.*run `mapdiag simulate` again"


def test_a_killed_simulation_is_refused_by_every_reader_entry(tmp_path: Path) -> None:
    """Regression: a `simulate` killed half-way (no completion marker) was accepted by `info`
    and `preprocess` without a word, as a smaller dataset."""
    root = sim_world(tmp_path / "world", complete=False)
    assert simulation_state(root) == "interrupted"
    for call in (
        lambda: detect_format(root),
        lambda: list_sessions("nclt", root),
        lambda: open_session("nclt", root, NCLT_DATE),
        lambda: open_nclt(root, NCLT_DATE),
        lambda: describe(root),
        lambda: preprocess(root, tmp_path / "stacks", progress=False),
    ):
        with pytest.raises(DatasetError, match=f"^{re.escape(str(root))}: {INTERRUPTED}"):
            call()
    assert not (tmp_path / "stacks").exists()


def test_the_cli_says_it_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = sim_world(tmp_path / "world", complete=False)
    assert main(["info", str(root)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and re.search(INTERRUPTED, err) and "a bug" not in err


@pytest.mark.parametrize(
    ("complete", "manifest", "state"),
    [
        (True, None, "complete"),  # a world from before manifests
        (False, {"kind": "simulated world", "complete": True}, "complete"),  # manifest only
        (True, {"kind": "simulated world", "complete": False}, "interrupted"),  # being rewritten
        (False, {"kind": "simulated world", "complete": False}, "interrupted"),
        (False, {"kind": "detection", "complete": True}, "interrupted"),  # not the world's
    ],
)
def test_simulation_state_reads_the_simulators_own_markers(
    tmp_path: Path, complete: bool, manifest: dict[str, object] | None, state: str
) -> None:
    root = sim_world(tmp_path / "world", complete=complete, manifest=manifest)
    assert simulation_state(root) == state
    if state == "complete":
        assert len(open_session("nclt", root, NCLT_DATE)) == 3
    else:
        with pytest.raises(DatasetError, match=INTERRUPTED):
            open_session("nclt", root, NCLT_DATE)


def test_a_dataset_without_simulator_markers_is_not_a_simulated_world(tmp_path: Path) -> None:
    write_nclt(tmp_path, tiny_clouds())
    (tmp_path / "sim").mkdir()  # a folder name proves nothing
    (tmp_path / "manifest.json").write_text("{not json")
    assert simulation_state(tmp_path) == "not simulated"
    assert len(open_session("nclt", tmp_path, NCLT_DATE)) == 3


def test_an_unreadable_world_manifest_counts_as_unfinished(tmp_path: Path) -> None:
    root = sim_world(tmp_path / "world", complete=True)
    (root / "manifest.json").write_text('{"kind": "simulated wor')  # cut by a kill
    assert simulation_state(root) == "interrupted"
