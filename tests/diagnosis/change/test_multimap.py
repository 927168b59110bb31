from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from diagnosis.change.multimap import MultiMapConfig, mutual_diagnosis
from tests.diagnosis.fakes import FixedLocalizer


def test_the_map_failing_where_others_succeed_is_flagged() -> None:
    # Maps a, b always top-rank place 0; map c always top-ranks place 1.
    locs = {
        "a": FixedLocalizer([0.7, 0.2, 0.1]),
        "b": FixedLocalizer([0.6, 0.3, 0.1]),
        "c": FixedLocalizer([0.2, 0.7, 0.1]),
    }
    images = torch.zeros(6, 1, 8, 8)
    targets = np.array([0, 0, 0, 1, 1, 1])
    out = mutual_diagnosis(locs, images, targets, MultiMapConfig(min_queries=3))
    assert out.places.tolist() == [0, 1]
    # place 0: c fails while a, b succeed -> c inconsistent 3/3.
    # place 1: a, b fail while only c succeeds -> others consistent 1/2 = 0.5 >= majority,
    # so a and b are blamed at place 1; c is consistent there.
    assert out.inconsistency.tolist() == [[0.0, 0.0, 1.0], [1.0, 1.0, 0.0]]
    assert out.flagged == [(0, "c"), (1, "a"), (1, "b")]
    assert "flagged for re-survey" in out.render()


def test_needs_two_maps_with_one_place_list() -> None:
    with pytest.raises(ValueError, match="at least two maps"):
        mutual_diagnosis({"a": FixedLocalizer([1.0, 0.0])}, torch.zeros(1, 1, 8, 8), np.array([0]))
    with pytest.raises(ValueError, match="different place list"):
        mutual_diagnosis(
            {"a": FixedLocalizer([1.0, 0.0]), "b": FixedLocalizer([1.0, 0.0, 0.0])},
            torch.zeros(1, 1, 8, 8),
            np.array([0]),
        )


def _world_truth():
    from toolkit.sim.objects import BOX, PART_DTYPE
    from toolkit.sim.truth import ObjectRecord, WorldTruth

    def obj(
        i: int, x: float, seasons: tuple[str, ...], z: tuple[float, float], a: float
    ) -> ObjectRecord:
        part = np.array([(i, BOX, x, 10.0, a, 2.0, 0.0, z[0], z[1])], dtype=PART_DTYPE)
        return ObjectRecord(i, "car", seasons, part)

    seasons = ("A", "B", "C")
    objects = {
        0: obj(0, 10.0, ("A", "B", "C"), (0.0, 2.0), 1.0),  # static: never counted
        1: obj(1, 10.0, ("A",), (0.0, 1.6), 4.0),  # in place 0, only in A: 8 m^2
        2: obj(2, 50.0, ("B",), (0.0, 1.6), 2.0),  # in place 1, only in B: 4 m^2
        3: obj(3, 50.0, ("C",), (3.0, 6.0), 3.0),  # in place 1, above the band: not counted
    }
    changes = {}
    for a in seasons:
        for b in seasons:
            if a != b:
                diff = [i for i, o in objects.items() if (a in o.seasons) != (b in o.seasons)]
                changes[(a, b)] = np.array(diff, dtype=np.int64)
    return WorldTruth(seasons, "A", objects, (10**6, 10**7), changes, 0.5)


def test_change_amounts_and_truth_scores(monkeypatch: pytest.MonkeyPatch) -> None:
    import toolkit.sim.truth as sim_truth
    from diagnosis.change.multimap import MultiMapResult, change_amounts, score_against_truth
    from toolkit.image.places import PlaceConfig, PlaceTable

    monkeypatch.setattr(sim_truth, "season_name", lambda s: s)
    truth = _world_truth()
    places = PlaceTable(PlaceConfig(), np.array([[0, 0], [1, 0]]), np.array([20, 20]))
    # queries from season A: map B differs by object 1 (place 0) and 2 (place 1); map C by
    # object 1 (place 0) and 3 (above the band).
    amounts = change_amounts(truth, places, np.array([0, 1]), ["A", "B", "C"], "A")
    np.testing.assert_allclose(amounts, [[0.0, 8.0, 8.0], [0.0, 4.0, 0.0]])
    # every object here is a car: leaving cars out leaves no change; crowns change nothing here
    none = change_amounts(truth, places, np.array([0, 1]), ["A", "B", "C"], "A",
                          unchanged_kinds=("car",))  # fmt: skip
    np.testing.assert_array_equal(none, np.zeros((2, 3)))
    same = change_amounts(truth, places, np.array([0, 1]), ["A", "B", "C"], "A",
                          unchanged_kinds=("crown",))  # fmt: skip
    np.testing.assert_array_equal(same, amounts)
    # an inconsistency that ranks B@0 and C@0 first finds the upper half exactly
    result = MultiMapResult(
        ["A", "B", "C"], np.array([0, 1]), np.zeros((1, 3), bool),
        np.array([[0.0, 0.9, 0.8], [0.0, 0.1, 0.0]]), np.array([5, 5]),
        [(0, "B"), (1, "B")], "A held-out",
    )  # fmt: skip
    s = score_against_truth(result, amounts)
    assert s["pairs"] == 4 and s["positive_rate"] == 0.5
    assert s["ap"] == 1.0 and s["spearman"] > 0.9
    assert s["flagged_precision"] == 0.5  # (0, B) is changed, (1, B) is not in the upper half


# ------------------------------------------------------------- mapdiag multimap's run folder
def _multimap(stacks: Path, classifier: Path, out: Path, *extra: str) -> int:
    from diagnosis.cli import main

    return main(
        ["-q", "multimap", str(stacks), "--classifier", str(classifier), "--out", str(out),
         "--device", "cpu", "--no-progress", *extra]
    )  # fmt: skip


@pytest.fixture
def base_classifiers(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every map's classifier is the base one: no fine-tuning (what is tested is not it)."""
    import diagnosis.localizer.maps

    monkeypatch.setattr(
        diagnosis.localizer.maps, "classifier_for_session", lambda _s, base, *a, **k: base
    )


def test_multimap_out_is_a_run_folder(
    tiny_stacks: Path,
    tiny_classifier_run: Path,
    tmp_path: Path,
    base_classifiers: None,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``multimap`` into the same ``--out`` with other sessions replaced ``multimap.json``
    (no manifest, no lock). Now: keyed, committed, refused unless --overwrite, reused."""
    import diagnosis.change.multimap as multimap
    from toolkit.core.runfolder import read_manifest

    calls = []
    real = multimap.diagnose_maps

    def counted(*args: Any, **kwargs: Any) -> multimap.MultiMapResult:
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(multimap, "diagnose_maps", counted)
    ckpt, out = tiny_classifier_run / "best.safetensors", tmp_path / "mm"
    first = ("--sessions", "2012-01-22", "2012-03-31")
    assert _multimap(tiny_stacks, ckpt, out, *first) == 0
    written = (out / "multimap.json").read_bytes()
    shown = capsys.readouterr().out
    # the same command: read back, not recomputed, the same table shown
    assert _multimap(tiny_stacks, ckpt, out, *first) == 0
    assert len(calls) == 1 and capsys.readouterr().out == shown
    # other sessions into the same folder: refused by name, the result kept
    other = ("--sessions", "2012-01-22", "2012-08-04")
    assert _multimap(tiny_stacks, ckpt, out, *other) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "sessions" in err and "--overwrite" in err
    assert (out / "multimap.json").read_bytes() == written
    manifest = read_manifest(out, multimap.MULTIMAP_KIND)
    assert manifest["key"]["sessions"] == ["2012-01-22", "2012-03-31"]
    # --overwrite replaces it
    assert _multimap(tiny_stacks, ckpt, out, *other, "--overwrite") == 0
    assert json.loads((out / "multimap.json").read_text())["maps"] == ["2012-01-22", "2012-08-04"]
    assert read_manifest(out, multimap.MULTIMAP_KIND)["key"]["sessions"][1] == "2012-08-04"


def test_result_reads_back_from_its_json() -> None:
    from diagnosis.change.multimap import MultiMapResult

    locs = {"a": FixedLocalizer([0.7, 0.3]), "b": FixedLocalizer([0.2, 0.8])}
    result = mutual_diagnosis(locs, torch.zeros(4, 1, 8, 8), np.array([0, 0, 1, 1]))
    result.query_set = "a held-out"
    record = json.loads(json.dumps({**result.to_dict(), "consistent": result.consistent.tolist()}))
    back = MultiMapResult.from_dict(record)
    assert back.render() == result.render() and back.flagged == result.flagged
    assert np.array_equal(back.consistent, result.consistent)
    assert back.query_session == "a"


def test_multimap_by_evidence(
    tiny_stacks: Path,
    tiny_classifier_run: Path,
    tmp_path: Path,
    base_classifiers: None,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Issue 19: ``--by evidence`` scores each map by the queries' change evidence against its
    own twins (here a change network's) on each place's ground, the same table as the library's
    :func:`~diagnosis.change.multimap_ground.ground_diagnosis`; ``--by pixels`` needs no
    classifier; an ``--evidence-*`` flag without ``--by evidence`` is refused by name."""
    from diagnosis.change.multimap import MultiMapResult
    from diagnosis.change.multimap_ground import GroundConfig, ground_diagnosis
    from diagnosis.evidence.learn_change import ChangeNetConfig, train_change_net
    from diagnosis.evidence.registry import EvidenceConfig
    from diagnosis.localizer.classifier import ClassifierLocalizer
    from toolkit.core.io import read_json
    from toolkit.image.preprocess import open_stacks

    stacks = open_stacks(tiny_stacks)
    tiny = ChangeNetConfig(steps=2, batch=2, channels=4, dim=4, donors=5)
    model = train_change_net(stacks.stacks[stacks.map_session], tiny, tmp_path / "net")
    maps = list(stacks.stacks)[:3]
    ckpt = tiny_classifier_run / "best.safetensors"
    args = ("--sessions", *maps, "--by", "evidence", "--evidence-kind", "learned",
            "--evidence-model", str(model), "--evidence-twins", "2")  # fmt: skip
    assert _multimap(tiny_stacks, ckpt, tmp_path / "ev", *args) == 0
    got = MultiMapResult.from_dict(read_json(tmp_path / "ev" / "multimap.json"))
    loc = ClassifierLocalizer.load(ckpt, "cpu")
    kind = EvidenceConfig(kind="learned", model=str(model), twins=2)
    want = ground_diagnosis(stacks, {m: (kind, loc) for m in maps}, ground=GroundConfig(twins=2))
    other = ground_diagnosis(stacks, {m: (kind, loc) for m in maps})  # the twins asked for count
    assert not np.allclose(other.inconsistency, want.inconsistency)
    assert got.maps == maps and got.query_set.endswith("held-out")
    assert np.array_equal(got.places, want.places)
    assert np.allclose(got.inconsistency, want.inconsistency, rtol=1e-5)
    assert (got.inconsistency >= 0).all() and got.inconsistency.max() > 0
    assert got.flagged == want.flagged
    capsys.readouterr()
    # the raw twin pixels: no classifier is loaded
    monkeypatch.setattr(ClassifierLocalizer, "load", None)
    assert _multimap(tiny_stacks, ckpt, tmp_path / "px", "--sessions", *maps, "--by", "pixels") == 0
    pixels = MultiMapResult.from_dict(read_json(tmp_path / "px" / "multimap.json"))
    assert np.allclose(
        pixels.inconsistency,
        ground_diagnosis(stacks, {m: (None, None) for m in maps}).inconsistency,
    )
    # an evidence flag the localization answers would not read
    assert _multimap(tiny_stacks, ckpt, tmp_path / "no", "--evidence-live-views", "4") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--evidence-live-views" in err and "--by evidence" in err
    assert not (tmp_path / "no").exists()
