"""``mapdiag score`` where nothing can be scored: refused in one line, not all-NaN metrics
written without a word (issue 15: ``score --truth data`` on a live = map session)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.fixtures.detection import MAP, NEW, fake_detection


def _score(detection: Path, stacks: Path, *extra: str) -> int:
    from diagnosis.cli import main

    return main(["-q", "score", str(detection), "--stacks", str(stacks), "--no-progress", *extra])


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


@pytest.mark.parametrize("truth", ["data", "exact"])
def test_a_live_session_that_is_the_map_session_is_refused(
    tiny_stacks: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], truth: str
) -> None:
    det = fake_detection(tmp_path / "det", tiny_stacks, live=MAP, map_session=MAP)
    assert _score(det, tiny_stacks, "--truth", truth) == 2
    err = _one_line(capsys)
    assert "is the map session" in err and MAP in err and "--map-session" in err
    assert not list(det.glob("scores_*.json"))  # nothing written


def test_a_truth_without_any_changed_cell_is_explained(
    tiny_stacks: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    import diagnosis.score.scoring as scoring

    real = scoring.truths_for

    def unchanged(*args: Any, **kwargs: Any) -> list[Any]:
        truths = real(*args, **kwargs)
        return [dataclasses.replace(t, changed=np.zeros_like(t.changed)) for t in truths]

    monkeypatch.setattr(scoring, "truths_for", unchanged)
    det = fake_detection(tmp_path / "det", tiny_stacks, live=NEW, map_session=MAP)
    assert _score(det, tiny_stacks, "--truth", "exact") == 2
    err = _one_line(capsys)
    assert "no changed cell" in err and "NaN" in err and f"{MAP} -> {NEW}" in err
    assert not list(det.glob("scores_*.json"))


def test_unchanged_kinds_are_refused_on_the_truth_from_data(
    tiny_stacks: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    det = fake_detection(tmp_path / "det", tiny_stacks, live=NEW, map_session=MAP)
    args = ("--truth", "data", "--truth-unchanged-kinds", "crown")
    assert _score(det, tiny_stacks, *args) == 2
    err = _one_line(capsys)
    assert "unchanged_kinds ['crown']" in err and "exact truth of a simulated world" in err
    assert not list(det.glob("scores_*.json"))


def test_a_truth_without_crowns_scores_beside_the_full_one(
    tiny_stacks: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from toolkit.core.io import read_json

    det = fake_detection(tmp_path / "det", tiny_stacks, live=NEW, map_session=MAP)
    assert _score(det, tiny_stacks, "--truth", "exact") == 0
    assert _score(det, tiny_stacks, "--truth", "exact", "--truth-unchanged-kinds", "crown") == 0
    full = read_json(det / "scores_exact.json")
    without = read_json(det / "scores_exact-without-crown.json")  # beside it, not over it
    # the winter map's crowns differ from spring's: fewer changed cells, the same images
    assert without["cell"]["positive_rate"] < full["cell"]["positive_rate"]
    assert without["cell"]["images_scored"] == full["cell"]["images_scored"] == 2


def test_nothing_to_score_reasons() -> None:
    from diagnosis.score.scoring import nothing_to_score

    @dataclasses.dataclass
    class Truth:
        changed: np.ndarray
        accepted: bool = True

    some = Truth(np.array([[False, True]]))
    none = Truth(np.zeros((1, 2), bool))
    rejected = Truth(np.array([[True, True]]), accepted=False)
    assert nothing_to_score([none, some]) is None  # type: ignore[list-item]
    assert "no changed cell" in str(nothing_to_score([none, rejected]))  # type: ignore[list-item]
    assert "1 of 2 scored" in str(nothing_to_score([none, rejected]))  # type: ignore[list-item]
    assert "registered" in str(nothing_to_score([rejected]))  # type: ignore[list-item]
    assert "no live images" in str(nothing_to_score([]))
