"""Map maintenance: halves, selection, evidence, database growth (known answers)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from diagnosis.update.evaluate import retrieval_hits
from diagnosis.update.halves import Halves, split_halves
from diagnosis.update.place_evidence import EvidenceConfig, PlaceEvidence, place_evidence
from diagnosis.update.retrieval import IndexUpdateConfig, updated_index
from diagnosis.update.selection import (
    SELECTIONS,
    SelectConfig,
    budget_count,
    select_images,
)
from retrieval.index import build_index
from tests.diagnosis.fakes import FixedLocalizer
from toolkit.core.errors import ConfigError, DatasetError


@dataclass
class FakeStack:
    """What the halves, the evidence and the database update read from an image stack."""

    traversals: np.ndarray
    places: np.ndarray
    session: str = "2012-03-31"
    path: Path = Path("stacks/2012-03-31")

    def __post_init__(self) -> None:
        n = len(self.places)
        self.poses = np.tile(np.eye(4), (n, 1, 1))
        self.poses[:, 0, 3] = 10.0 * np.arange(n)  # image i at x = 10 i m
        self.stamps = np.arange(n, dtype=np.int64) * 1_000_000

    @property
    def xy(self) -> np.ndarray:
        return self.poses[:, :2, 3]

    def float_images(self, index: np.ndarray) -> np.ndarray:
        return np.zeros((len(index), 1, 8, 8), np.float32)


def two_drives(per: int = 10, places: int = 3) -> FakeStack:
    """Two traversals of ``per`` images over ``places`` places (one image outside any)."""
    p = np.arange(per) * places // per
    p[-1] = -1  # the last image of each drive lies outside every place class
    return FakeStack(np.repeat([0, 1], per), np.tile(p, 2))


class TestHalves:
    def test_known_split(self) -> None:
        h = split_halves(two_drives(), eval_traversals=1)  # type: ignore[arg-type]
        # traversal 0 = images 0..9, traversal 1 = 10..19; images 9 and 19 have no place
        assert h.update.tolist() == list(range(9))
        assert h.evaluate.tolist() == list(range(10, 19))
        assert (h.update_traversals, h.eval_traversals) == ((0,), (1,))

    def test_one_traversal_is_refused(self) -> None:
        once = FakeStack(np.zeros(5, int), np.zeros(5, int))
        with pytest.raises(DatasetError, match=r"driven 1 time.*--query-traversals 2"):
            split_halves(once)  # type: ignore[arg-type]

    def test_three_traversals_hold_out_the_last_two(self) -> None:
        s = FakeStack(np.repeat([0, 1, 2], 4), np.zeros(12, int))
        h = split_halves(s, eval_traversals=2)  # type: ignore[arg-type]
        assert h.update.tolist() == [0, 1, 2, 3] and h.evaluate.tolist() == list(range(4, 12))

    def test_check_unseen_names_a_leak(self) -> None:
        h = split_halves(two_drives())  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="1 evaluation-half image"):
            h.check_unseen(np.array([0, 12]), "training")
        h.check_unseen(np.array([0, 5]), "training")


def evidence_by_hand() -> tuple[Halves, PlaceEvidence]:
    """Seven update images over three places; place 1 fails most, then 2, then 0."""
    ids = np.arange(7)
    halves = Halves(ids, np.arange(7, 10), (0,), (1,))
    ev = PlaceEvidence(
        places=np.array([0, 1, 2]),
        counts=np.array([2, 3, 2]),
        failure=np.array([0.1, 0.9, 0.5]),
        multimap=np.zeros(3),
        change=np.zeros(3),
        image_ids=ids,
        image_places=np.array([0, 0, 1, 1, 1, 2, 2]),
        image_failure=np.array([0.1, 0.1, 0.7, 1.0, 1.0, 0.2, 0.8]),
        sources=("failure",),
    )
    return halves, ev


class TestSelection:
    def test_diagnosis_spends_the_budget_in_evidence_order(self) -> None:
        halves, ev = evidence_by_hand()
        places = np.array([0, 0, 1, 1, 1, 2, 2, 0, 1, 2])
        cfg = SelectConfig(select="diagnosis", budget=4 / 7, unit="place")
        sel = select_images(halves, cfg, places, ev)
        # place 1 first (failure 0.9): images 3 and 4 (1.0, tie broken by index), then 2 (0.7);
        # then place 2 (0.5): its worst image 6 (0.8). Place 0 (0.1) gets nothing.
        assert sel.order.tolist() == [3, 4, 2, 6]
        assert sel.places == (1, 2)
        assert sel.indices.tolist() == [2, 3, 4, 6]

    def test_image_unit_ranks_images_first(self) -> None:
        halves, ev = evidence_by_hand()
        cfg = SelectConfig(select="diagnosis", budget=4 / 7, unit="image")
        sel = select_images(halves, cfg, np.zeros(10, int), ev)
        # failures 1.0, 1.0 (place 1), 0.8 (place 2), 0.7 (place 1)
        assert sel.order.tolist() == [3, 4, 6, 2]

    def test_spacing_defers_near_duplicates(self) -> None:
        halves, ev = evidence_by_hand()
        ev.image_xy = np.stack([10.0 * np.arange(7), np.zeros(7)], axis=1)
        ev.image_xy[4] = ev.image_xy[3] + [1.0, 0.0]  # image 4 is 1 m from image 3
        cfg = SelectConfig(select="diagnosis", budget=4 / 7, unit="image", spacing_m=2.0)
        # image order 3, 4, 6, 2, ...: 4 lies within 2 m of 3 and waits behind the rest
        assert select_images(halves, cfg, np.zeros(10, int), ev).order.tolist() == [3, 6, 2, 5]

    def test_multimap_evidence_reorders_places(self) -> None:
        halves, ev = evidence_by_hand()
        ev.multimap = np.array([1.0, 0.0, 0.0])  # place 0: the other maps localize, this fails
        cfg = SelectConfig(select="diagnosis", budget=2 / 7, unit="place")
        sel = select_images(halves, cfg, np.array([0, 0, 1, 1, 1, 2, 2, 0, 1, 2]), ev)
        # scores 0.1 + 0.5 * 1 = 0.6 > 0.5: place 0 now comes second; budget 2 still place 1
        assert sel.places == (1,)
        sel = select_images(
            halves, SelectConfig(budget=5 / 7, unit="place"), np.array([0, 0, 1, 1, 1, 2, 2]), ev
        )
        assert sel.places == (1, 0)

    @settings(max_examples=40, deadline=None)
    @given(
        u=st.integers(1, 60),
        budget=st.floats(0.01, 1.0),
        seed=st.integers(0, 99),
        method=st.sampled_from(["random", "uniform"]),
    )
    def test_random_and_uniform_spend_exactly_the_budget(
        self, u: int, budget: float, seed: int, method: str
    ) -> None:
        halves = Halves(np.arange(u) * 2, np.arange(u) * 2 + 1, (0,), (1,))  # interleaved
        sel = select_images(
            halves, SelectConfig(select=method, budget=budget, seed=seed), np.zeros(2 * u, int)
        )
        assert len(sel.indices) == budget_count(budget, u) == max(1, min(u, round(budget * u)))
        assert len(np.unique(sel.indices)) == len(sel.indices)
        assert np.isin(sel.indices, halves.update).all()
        assert not np.isin(sel.indices, halves.evaluate).any()

    def test_uniform_is_evenly_spaced(self) -> None:
        halves = Halves(np.arange(100, 110), np.arange(5), (1,), (0,))
        sel = select_images(halves, SelectConfig(select="uniform", budget=0.4), np.zeros(110, int))
        # 4 of 10: positions floor((k + 0.5) * 2.5) = 1, 3, 6, 8
        assert sel.indices.tolist() == [101, 103, 106, 108]

    def test_random_is_seeded(self) -> None:
        halves = Halves(np.arange(50), np.arange(50, 60), (0,), (1,))
        a, b, c = (
            select_images(
                halves, SelectConfig(select="random", budget=0.2, seed=s), np.zeros(60, int)
            )
            for s in (3, 3, 4)
        )
        assert np.array_equal(a.indices, b.indices) and not np.array_equal(a.indices, c.indices)

    def test_all_takes_the_whole_update_half(self) -> None:
        halves, _ = evidence_by_hand()
        sel = select_images(halves, SelectConfig(select="all", budget=0.05), np.zeros(10, int))
        assert sel.indices.tolist() == list(range(7)) and sel.budget == 1.0

    def test_every_method_keeps_off_the_evaluation_half(self) -> None:
        halves, ev = evidence_by_hand()
        for method in SELECTIONS:
            for budget in (0.05, 0.5, 1.0):
                sel = select_images(
                    halves, SelectConfig(select=method, budget=budget), np.zeros(10, int), ev
                )
                assert not np.isin(sel.order, halves.evaluate).any(), method

    def test_errors(self) -> None:
        halves, ev = evidence_by_hand()
        with pytest.raises(ConfigError, match="needs the place evidence"):
            select_images(halves, SelectConfig(), np.zeros(10, int))
        with pytest.raises(ValueError, match=r"SelectConfig.budget must be a number in \(0, 1\]"):
            SelectConfig(budget=0.0)
        with pytest.raises(ConfigError, match="budget"):
            budget_count(1.5, 10)
        other = Halves(np.arange(1, 8), np.arange(8, 10), (0,), (1,))
        with pytest.raises(ValueError, match="other images than the update half"):
            select_images(other, SelectConfig(), np.zeros(10, int), ev)


class TestPlaceEvidence:
    def test_failure_is_the_mass_on_wrong_places(self) -> None:
        stack = FakeStack(np.repeat([0, 1], 4), np.array([0, 0, 1, 1, 0, 0, 1, 1]))
        loc = FixedLocalizer([0.7, 0.2, 0.1])  # always place 0 at p = 0.7
        ev = place_evidence(loc, stack, np.arange(4))  # type: ignore[arg-type]
        # place 0: 1 - 0.7 = 0.3; place 1: 1 - 0.2 = 0.8
        np.testing.assert_allclose(ev.failure, [0.3, 0.8], atol=1e-6)
        assert ev.places.tolist() == [0, 1] and ev.counts.tolist() == [2, 2]
        assert ev.sources == ("failure",)

    def test_multimap_blames_this_map_where_others_succeed(self) -> None:
        stack = FakeStack(np.repeat([0, 1], 4), np.array([0, 0, 1, 1, 0, 0, 1, 1]))
        this = FixedLocalizer([0.7, 0.2, 0.1])
        other = FixedLocalizer([0.1, 0.8, 0.1])  # another map that localizes place 1
        ev = place_evidence(this, stack, np.arange(4), others={"SP": other})  # type: ignore[arg-type]
        # place 0: this map right -> 0; place 1: this wrong, the other right -> 1
        np.testing.assert_allclose(ev.multimap, [0.0, 1.0])
        assert ev.sources == ("failure", "multimap")

    def test_weights(self) -> None:
        _, ev = evidence_by_hand()
        ev.change = np.array([1.0, 0.0, 0.5])
        cfg = EvidenceConfig(failure_weight=1.0, multimap_weight=0.0, change_weight=0.2)
        np.testing.assert_allclose(ev.scores(cfg), [0.3, 0.9, 0.6])
        with pytest.raises(ValueError, match="not all 0"):
            EvidenceConfig(failure_weight=0, multimap_weight=0, change_weight=0)


class TestDatabaseUpdate:
    def make(self) -> tuple[object, FakeStack]:
        rng = np.random.default_rng(0)
        poses = np.tile(np.eye(4), (5, 1, 1))
        poses[:, 0, 3] = [0.0, 10.0, 20.0, 30.0, 40.0]
        index = build_index(
            rng.random((5, 4)).astype(np.float32), poses, np.array([0, 0, 1, 1, 2]), session="WI"
        )
        stack = FakeStack(np.zeros(3, int), np.array([0, 1, 2]))  # new images at x = 0, 10, 20
        return index, stack

    def test_grows_and_finds_the_new_image(self) -> None:
        index, stack = self.make()
        z = np.full((1, 4), 5.0, np.float32)  # far from every old descriptor (all in [0, 1])
        grown = updated_index(index, z, stack, np.array([2]))  # type: ignore[arg-type]
        assert len(grown) == 6 and grown.item_sessions[-1] == "2012-03-31"
        assert grown.image_index[-1] == 2 and grown.places[-1] == 2
        np.testing.assert_allclose(grown.xy[-1], [20.0, 0.0])
        assert retrieval_hits(grown, z, np.array([[20.0, 0.0]]), 5.0).tolist() == [True]
        assert retrieval_hits(index, z, np.array([[20.0, 0.0]]), 5.0).tolist() == [False]

    def test_drop_stale_removes_the_map_items_there(self) -> None:
        index, stack = self.make()
        cfg = IndexUpdateConfig(drop_stale=True, drop_radius_m=5.0)
        z = np.zeros((2, 4), np.float32)
        grown = updated_index(index, z, stack, np.array([0, 2]), cfg)  # type: ignore[arg-type]
        # new images at x = 0 and 20 m remove the map items at 0 and 20 m (10, 30, 40 stay)
        assert len(grown) == 5
        assert sorted(grown.xy[grown.item_sessions == "WI", 0].tolist()) == [10.0, 30.0, 40.0]
        assert grown.header["update"] == {"new_session": "2012-03-31", "added": 2, "dropped": 2}


class TestUpdateStep:
    """The one orchestration of an update (the command and every experiment arm)."""

    def test_select_then_before_then_update(self) -> None:
        from diagnosis.update.pipeline import Diagnosis, update_step

        halves, ev = evidence_by_hand()
        stack = FakeStack(np.repeat([0, 1], 5), np.array([0, 0, 1, 1, 1, 2, 2, 0, 1, 2]))
        calls: list[tuple[object, str]] = []

        def run(selection: object, name: str) -> np.ndarray:
            calls.append((None if selection is None else selection.indices.tolist(), name))  # type: ignore[attr-defined]
            return np.array([selection is not None] * 3)

        diagnosis = Diagnosis(stack, halves, ev)  # type: ignore[arg-type]
        cfg = SelectConfig(select="diagnosis", budget=2 / 7)
        step = update_step(diagnosis, cfg, run, name="arm")
        assert calls == [(None, "none"), ([3, 4], "arm")]  # before, then the update
        assert step.selection.indices.tolist() == [3, 4]
        assert step.before.tolist() == [False] * 3 and step.after.tolist() == [True] * 3
        calls.clear()
        known = np.array([True, False, True])
        step = update_step(diagnosis, cfg, run, name="again", before=known)
        assert calls == [([3, 4], "again")] and step.before is known  # not measured again


def test_selection_registry_matches_the_cli_choices() -> None:
    from typing import get_args, get_type_hints

    assert set(get_args(get_type_hints(SelectConfig)["select"])) == set(SELECTIONS)
    assert torch.is_tensor(torch.zeros(1))


# ---------------------------------------------------------------- end to end, tiny world
MAP, NEW = "2012-01-22", "2012-03-31"


@pytest.fixture(scope="module")
def twice(tiny_world_twice: Path) -> Path:
    return tiny_world_twice / "stacks" / "cpu"


@pytest.fixture(scope="module")
def base_classifier(twice: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from diagnosis.cli import main

    run = tmp_path_factory.mktemp("clf")
    rc = main(
        ["-q", "train-classifier", str(twice), "--out", str(run), "--train-epochs", "6",
         "--train-device", "cpu", "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    return run / "best.safetensors"


def _update(twice: Path, checkpoint: Path, out: Path, *extra: str) -> int:
    from diagnosis.cli import main

    return main(
        ["-q", "update", str(twice), "--map", MAP, "--new", NEW, "--checkpoint", str(checkpoint),
         "--out", str(out), "--device", "cpu", "--no-progress", "--classifier-device", "cpu",
         *extra]
    )  # fmt: skip


class TestUpdateCommand:
    def test_classifier_update_end_to_end(
        self, twice: Path, base_classifier: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
    ) -> None:
        from diagnosis.localizer.classifier import ClassifierLocalizer
        from diagnosis.update.classifier import ClassifierUpdater
        from diagnosis.update.evaluate import localized
        from toolkit.core.io import read_json
        from toolkit.image.preprocess import open_stacks

        out = tmp_path / "upd"
        assert _update(twice, base_classifier, out, "--budget", "0.2", "--select", "diagnosis") == 0
        assert "diagnosis at 20%" in capsys.readouterr().out
        stack = open_stacks(twice).stacks[NEW]
        halves = split_halves(stack)
        metrics, sel = read_json(out / "metrics.json"), read_json(out / "selection.json")
        assert metrics["images"] == len(sel["indices"]) == round(0.2 * len(halves.update))
        chosen = np.array(sel["indices"])
        assert np.isin(chosen, halves.update).all() and not np.isin(chosen, halves.evaluate).any()
        assert (stack.traversals[chosen] == 0).all()  # the update traversal only
        # the diagnosis spent the budget where the map fails (failure alone: no other maps and
        # no change maps were given), so its worst place is among those re-surveyed
        ev = sel["evidence"]
        assert ev["sources"] == ["failure"]
        worst = ev["places"][int(np.argmax(ev["failure"]))]
        assert worst in sel["places"]
        updated = ClassifierLocalizer.load(out / "classifier" / "last.safetensors", "cpu")
        hits = localized(updated, stack, halves.evaluate)
        after = hits.mean()
        assert after == pytest.approx(metrics["after"])
        # the head-only update answers from cached body features exactly as the whole network
        updater = ClassifierUpdater(open_stacks(twice), base_classifier)
        last = out / "classifier" / "last.safetensors"
        assert np.array_equal(updater.localized(last, NEW, halves.evaluate), hits)
        assert after > 2.0 / len(updated.places)  # far above chance
        assert after >= metrics["before"] - 0.05  # 20% of a new season does not make it worse
        # a rerun of the same configuration reuses the run; another configuration is refused
        assert _update(twice, base_classifier, out, "--budget", "0.2", "--select", "diagnosis") == 0
        assert _update(twice, base_classifier, out, "--budget", "0.4") == 2
        assert "different configuration" in capsys.readouterr().err

    def test_retrieval_update_grows_the_database(self, twice: Path, tmp_path: Path) -> None:
        from retrieval.descriptor import DescriptorConfig, build_descriptor
        from retrieval.index import DescriptorIndex
        from toolkit.core.config import to_dict
        from toolkit.core.io import read_json
        from toolkit.learn.checkpoint import save_checkpoint
        from toolkit.learn.splits import SplitConfig

        torch.manual_seed(0)
        arch = DescriptorConfig(width=8, dim=16, disc_width=8)
        header = {
            "kind": "descriptor",
            "architecture": to_dict(arch),
            "input_shape": [1, 128, 128],
            "config": {"split": to_dict(SplitConfig()), "database_spacing_m": 0.0},
        }
        ckpt = save_checkpoint(
            tmp_path / "desc" / "best.safetensors",
            {"model": build_descriptor(arch, 1).state_dict()},
            header,
        )
        out = tmp_path / "upd"
        rc = _update(
            twice, ckpt, out, "--localizer", "retrieval", "--select", "uniform", "--budget", "0.1"
        )
        assert rc == 0
        before = DescriptorIndex.load(out / "map-index")
        after = DescriptorIndex.load(out / "index")
        metrics = read_json(out / "metrics.json")
        assert len(after) == len(before) + metrics["images"]
        assert after.header["update"]["added"] == metrics["images"]
        assert (after.item_sessions == NEW).sum() == metrics["images"]

    def test_a_season_driven_once_is_refused(
        self, tiny_world: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
    ) -> None:
        from toolkit.image.preprocess import open_stacks

        stacks = tiny_world / "stacks" / "cpu"
        if len(np.unique(open_stacks(stacks).stacks[NEW].traversals)) > 1:
            pytest.skip("the tiny preset drives its query seasons more than once")
        rc = _update(stacks, tmp_path / "missing.safetensors", tmp_path / "upd")
        err = capsys.readouterr().err
        assert rc == 2 and len(err.strip().splitlines()) == 1
        assert "driven 1 time(s)" in err and "--query-traversals 2" in err
