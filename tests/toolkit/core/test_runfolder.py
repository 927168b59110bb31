"""Run folders: keyed, whole or nothing, one writer at a time (toolkit.core.runfolder)."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from toolkit.core.errors import ConfigError, DatasetError
from toolkit.core.io import write_json, write_text
from toolkit.core.runfolder import (
    MANIFEST,
    content_id,
    fingerprint,
    key_difference,
    open_run,
    read_manifest,
    record_entry,
)

KEY = {"config": {"windows": 8, "mode": "keep"}, "inputs": {"stack": "abc"}}


def write(folder: Path, key: dict, text: str = "maps", overwrite: bool | str = False) -> bool:
    """One writer: returns whether it found the result done."""
    with open_run(folder, "detection", key, overwrite=overwrite) as run:  # type: ignore[arg-type]
        if run.done:
            return True
        run.begin()
        write_text(folder / "maps.txt", text)
        write_json(folder / "detection.json", {"text": text})
        run.commit()
    return False


class TestKeys:
    def test_fingerprint_is_order_free_and_content_sensitive(self) -> None:
        a = fingerprint({"a": 1, "b": [1, 2]})
        assert a == fingerprint({"b": [1, 2], "a": 1})
        assert a != fingerprint({"a": 1, "b": [2, 1]})
        assert len(a) == 64

    def test_key_difference_names_the_first_differing_field(self) -> None:
        new = {"config": {"windows": 16, "mode": "keep"}, "inputs": {"stack": "abc"}}
        assert key_difference(KEY, new) == ("config.windows", 8, 16)
        assert key_difference(KEY, dict(KEY)) is None
        assert key_difference({"a": 1}, {"a": 1, "b": 2}) == ("b", None, 2)


class TestWriters:
    def test_commit_then_same_key_is_done(self, tmp_path: Path) -> None:
        assert not write(tmp_path / "d", KEY)
        assert write(tmp_path / "d", KEY)
        manifest = read_manifest(tmp_path / "d", "detection")
        assert set(manifest["files"]) == {"maps.txt", "detection.json"}
        assert manifest["complete"] and manifest["key"] == KEY

    def test_another_configuration_is_refused_by_field_unless_overwrite(
        self, tmp_path: Path
    ) -> None:
        """Regression: `detect` into a folder of a different configuration replaced it silently
        and left the old scores_*.json beside the new maps."""
        folder = tmp_path / "d"
        write(folder, KEY)
        write_json(folder / "scores_exact.json", {"map": 0.5})  # what `score` adds later
        record_entry(folder, "scores_exact.json")
        other = {**KEY, "config": {"windows": 16, "mode": "keep"}}
        with pytest.raises(ConfigError, match=r"d: holds a detection of a different configuration "
                           r"\(config.windows 8 there, 16 asked\); pass --overwrite"):  # fmt: skip
            write(folder, other)
        assert (folder / "maps.txt").read_text() == "maps"  # untouched
        assert not write(folder, other, "new maps", overwrite=True)
        assert sorted(p.name for p in folder.iterdir()) == [
            ".lock", "detection.json", MANIFEST, "maps.txt",
        ]  # fmt: skip
        assert (folder / "maps.txt").read_text() == "new maps"

    def test_stale_replaces_another_key_and_keeps_the_same(self, tmp_path: Path) -> None:
        folder = tmp_path / "d"
        write(folder, KEY)
        assert write(folder, KEY, overwrite="stale")
        assert not write(folder, {**KEY, "inputs": {"stack": "def"}}, "b", overwrite="stale")
        assert (folder / "maps.txt").read_text() == "b"

    def test_foreign_files_are_refused(self, tmp_path: Path) -> None:
        (tmp_path / "notes.txt").write_text("the user's")
        with pytest.raises(ConfigError, match="holds files mapdiag did not write"):
            write(tmp_path, KEY)
        assert (tmp_path / "notes.txt").read_text() == "the user's"

    def test_another_kind_is_refused(self, tmp_path: Path) -> None:
        with open_run(tmp_path, "training", KEY) as run:
            run.begin()
            run.commit()
        with pytest.raises(ConfigError, match="holds a training, not a detection"):
            write(tmp_path, KEY)


class TestReaders:
    def test_interrupted_writer_leaves_a_folder_readers_refuse(self, tmp_path: Path) -> None:
        """Regression: a `detect` killed mid-write left maps of the new run beside ranks and
        detection.json of the old one, and `score` accepted the mix."""
        folder = tmp_path / "d"
        write(folder, KEY)
        other = {**KEY, "config": {"windows": 16, "mode": "keep"}}
        with pytest.raises(KeyboardInterrupt), open_run(folder, "detection", other,
                                                        overwrite=True) as run:  # fmt: skip
            run.begin()
            write_text(folder / "maps.txt", "new maps")
            raise KeyboardInterrupt  # killed before detection.json and the commit
        with pytest.raises(DatasetError, match="d: incomplete detection: its writer was "
                           "interrupted or is still running"):  # fmt: skip
            read_manifest(folder, "detection")
        # The next writer of the same key is not fooled either: it writes afresh.
        assert not write(folder, other, "new maps")

    def test_a_file_changed_after_the_commit_is_mixed(self, tmp_path: Path) -> None:
        folder = tmp_path / "d"
        write(folder, KEY)
        first = content_id(folder, "detection")
        write_text(folder / "maps.txt", "other maps")
        with pytest.raises(DatasetError, match="mixed detection: maps.txt"):
            read_manifest(folder, "detection")
        assert not write(folder, KEY)  # not done: rewritten
        assert content_id(folder, "detection") == first

    def test_missing_manifest_names_the_folder(self, tmp_path: Path) -> None:
        with pytest.raises(DatasetError, match=f"{tmp_path}: not a complete detection"):
            read_manifest(tmp_path, "detection", "run `mapdiag detect`")


class TestLock:
    def test_concurrent_writers_are_serialised(self, tmp_path: Path) -> None:
        """Regression: two writers with different settings at once ended with a mixed folder;
        the second now waits, then finds the first's result and refuses it."""
        folder = tmp_path / "d"
        entered = threading.Event()
        outcome: list[str] = []

        def first() -> None:
            with open_run(folder, "detection", KEY) as run:
                entered.set()
                run.begin()
                time.sleep(0.5)
                write_text(folder / "maps.txt", "first")
                run.commit()
                outcome.append("first")

        t = threading.Thread(target=first)
        t.start()
        entered.wait()
        code = (
            "import sys; from toolkit.core.runfolder import open_run\n"
            "key = {'config': {'windows': 16, 'mode': 'keep'}, 'inputs': {'stack': 'abc'}}\n"
            "with open_run(sys.argv[1], 'detection', key): pass\n"
        )
        proc = subprocess.run(
            [sys.executable, "-c", code, str(folder)], capture_output=True, text=True
        )
        t.join()
        assert outcome == ["first"]
        assert proc.returncode != 0 and "config.windows 8 there, 16 asked" in proc.stderr
        assert read_manifest(folder, "detection")["key"] == KEY
