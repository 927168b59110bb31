"""``mapdiag update``'s inputs: checked against the seasons they claim, keyed by content.

A detection of another season or of other stacks, and a database not of the map session
(the new season's own, another descriptor's), were used without a word (issue 15); an update
rerun after its detection changed at the same path answered from the old result. The worlds
are the tiny ones; the descriptor is an untrained one (nothing here depends on its quality).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch

from diagnosis.change.detect import Detection
from tests.fixtures.detection import MAP, NEW, fake_detection

OTHER = "2012-08-04"


@pytest.fixture(scope="module")
def twice(tiny_world_twice: Path) -> Path:
    return tiny_world_twice / "stacks" / "cpu"


def _descriptor(path: Path, seed: int) -> Path:
    from retrieval.descriptor import DescriptorConfig, build_descriptor
    from toolkit.core.config import to_dict
    from toolkit.learn.checkpoint import save_checkpoint
    from toolkit.learn.splits import SplitConfig

    torch.manual_seed(seed)
    arch = DescriptorConfig(width=8, dim=16, disc_width=8)
    header = {
        "kind": "descriptor",
        "architecture": to_dict(arch),
        "input_shape": [1, 128, 128],
        "config": {"split": to_dict(SplitConfig()), "database_spacing_m": 0.0},
    }
    return save_checkpoint(path, {"model": build_descriptor(arch, 1).state_dict()}, header)


@pytest.fixture(scope="module")
def descriptor(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _descriptor(tmp_path_factory.mktemp("desc") / "best.safetensors", 0)


@pytest.fixture(scope="module")
def map_index(twice: Path, descriptor: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from diagnosis.localizer.maps import index_for_session
    from toolkit.image.preprocess import open_stacks

    out = tmp_path_factory.mktemp("map-index")
    return index_for_session(open_stacks(twice), descriptor, MAP, out, progress=False)


def _update(twice: Path, checkpoint: Path, out: Path, *extra: str) -> int:
    from diagnosis.cli import main

    return main(
        ["-q", "update", str(twice), "--map", MAP, "--new", NEW, "--checkpoint", str(checkpoint),
         "--localizer", "retrieval", "--select", "uniform", "--budget", "0.1", "--out", str(out),
         "--device", "cpu", "--no-progress", *extra]
    )  # fmt: skip


def _refused(capsys: pytest.CaptureFixture[str], *words: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for word in words:
        assert word in err, err
    return err


class TestDetectionChecked:
    def test_a_detection_of_another_season_is_refused(
        self, twice: Path, descriptor: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
    ) -> None:
        det = fake_detection(tmp_path / "det", twice, live=OTHER)
        rc = _update(twice, descriptor, tmp_path / "upd", "--detection", str(det))
        assert rc == 2
        _refused(capsys, str(det), "live_session", repr(OTHER), repr(NEW))
        assert not (tmp_path / "upd").exists()  # refused before anything was written

    def test_a_detection_of_other_stacks_is_refused(
        self, twice: Path, descriptor: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
    ) -> None:
        det = fake_detection(tmp_path / "det", twice, live_content="f" * 64)
        assert _update(twice, descriptor, tmp_path / "upd", "--detection", str(det)) == 2
        _refused(capsys, str(det), "live_content", "'ffffffffffff'", "other stacks")

    def test_a_detection_against_another_map_is_refused(
        self, twice: Path, descriptor: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
    ) -> None:
        det = fake_detection(tmp_path / "det", twice, map_session=OTHER)
        assert _update(twice, descriptor, tmp_path / "upd", "--detection", str(det)) == 2
        _refused(capsys, str(det), "map_session", repr(OTHER), repr(MAP))


class TestIndexChecked:
    def test_the_new_seasons_own_database_is_refused(
        self, twice: Path, descriptor: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
    ) -> None:
        from diagnosis.localizer.maps import index_for_session
        from toolkit.image.preprocess import open_stacks

        own = index_for_session(
            open_stacks(twice), descriptor, NEW, tmp_path / "new-index", progress=False
        )
        assert _update(twice, descriptor, tmp_path / "upd", "--index", str(own)) == 2
        _refused(capsys, str(own), "session_names", repr([NEW]), repr(MAP))

    def test_a_database_of_another_descriptor_is_refused(
        self, twice: Path, map_index: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
    ) -> None:
        other = _descriptor(tmp_path / "other" / "best.safetensors", 1)
        assert _update(twice, other, tmp_path / "upd", "--index", str(map_index)) == 2
        _refused(capsys, str(map_index), "descriptor", str(other))
        assert not (tmp_path / "upd").exists()  # refused before the run folder was begun

    def test_a_database_of_another_map_stack_is_refused(
        self, twice: Path, descriptor: Path, map_index: Path, tmp_path: Path,
        capsys: pytest.CaptureFixture[str],
    ) -> None:  # fmt: skip
        """The map's database from other stacks of the same session (its manifest's stack)."""
        import shutil

        from retrieval.index import INDEX_KIND
        from toolkit.core.runfolder import open_run, read_manifest

        copy = tmp_path / "index"
        shutil.copytree(map_index, copy)
        key = {**read_manifest(copy, INDEX_KIND)["key"], "stack": "e" * 64}
        with open_run(copy, INDEX_KIND, key, overwrite=True) as run:  # rewritten, other key
            run.begin()
            shutil.copytree(
                map_index, copy, dirs_exist_ok=True, ignore=lambda *_: ["manifest.json"]
            )
            run.commit()
        assert _update(twice, descriptor, tmp_path / "upd", "--index", str(copy)) == 2
        _refused(capsys, str(copy), "another 2012-01-22 stack", "'eeeeeeeeeeee'")


def test_a_changed_detection_at_the_same_path_is_not_answered_from_the_old_result(
    twice: Path,
    descriptor: Path,
    map_index: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The update's key held the detection's live-stack path only: a detection rewritten in
    place (other images, other maps) returned the result made with the old one."""
    import diagnosis.update.pipeline as pipeline
    from toolkit.core.runfolder import read_manifest
    from toolkit.image.preprocess import open_stacks

    calls = []
    real = pipeline._update

    def counted(*args: Any) -> dict[str, Any]:
        calls.append(1)
        return real(*args)

    monkeypatch.setattr(pipeline, "_update", counted)
    det, out = tmp_path / "det", tmp_path / "upd"
    fake_detection(det, twice)
    extra = ("--detection", str(det), "--index", str(map_index))
    assert _update(twice, descriptor, out, *extra) == 0
    assert _update(twice, descriptor, out, *extra) == 0
    assert len(calls) == 1  # the same inputs: the result is reused
    fake_detection(det, twice, note="rewritten")  # same path, other content
    assert _update(twice, descriptor, out, *extra) == 0
    assert len(calls) == 2  # recomputed, not the stale result
    inputs = read_manifest(out, pipeline.UPDATE_KIND)["inputs"]
    from diagnosis.update.inputs import detection_identity, stacks_identity

    assert inputs["detection"] == detection_identity(Detection.load(det), det)
    assert inputs["stacks"] == stacks_identity(open_stacks(twice))
    assert inputs["index"] is not None
