"""mapdiag deletes or overwrites only what it wrote itself, known by its manifest: never a
user's folder it merely recognises by name, never an input (toolkit.core.runfolder)."""

from __future__ import annotations

from pathlib import Path

import pytest

from diagnosis.cli import main
from toolkit.core.errors import ConfigError
from toolkit.core.io import read_json, write_json
from toolkit.core.runfolder import MANIFEST, check_apart, open_run, record_entry

KEY = {"config": {"windows": 8}}


def listing(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` with its content (what a user would check)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def user_nclt(root: Path) -> Path:
    """A user's own NCLT-style data: scans under the NCLT dates and a ground-truth CSV."""
    scans = root / "2012-01-22" / "velodyne_sync"
    scans.mkdir(parents=True)
    for i in range(3):
        (scans / f"13266{i}.bin").write_bytes(bytes([i]) * 64)
    (root / "ground_truth").mkdir()
    (root / "ground_truth" / "groundtruth_2012-01-22.csv").write_text("1,0,0,0,0,0,0\n")
    return root


def write(folder: Path, key: dict[str, object], text: str = "maps", **kw: object) -> None:
    with open_run(folder, "detection", key, **kw) as run:  # type: ignore[arg-type]
        run.begin()
        (folder / "maps.txt").write_text(text)
        run.commit()


class TestForeignFolders:
    @pytest.mark.parametrize("overwrite", [False, True])
    def test_a_folder_without_manifest_is_refused_even_with_overwrite(
        self, tmp_path: Path, overwrite: bool
    ) -> None:
        """Regression: --overwrite emptied any folder, and a folder holding files with the
        names of an older mapdiag layout (config.json, metrics.csv, data/) was rewritten."""
        folder = tmp_path / "mine"
        folder.mkdir()
        write_json(folder / "config.json", {"user": True})
        (folder / "metrics.csv").write_text("epoch,loss\n")
        before = listing(folder)
        with pytest.raises(ConfigError, match=r"holds files mapdiag did not write \(config.json"):
            write(folder, KEY, overwrite=overwrite)
        assert listing(folder) == before
        assert sorted(p.name for p in folder.iterdir()) == ["config.json", "metrics.csv"]

    def test_overwrite_removes_only_what_the_manifest_lists_and_says_so(
        self, tmp_path: Path, caplog: pytest.LogCaptureFixture
    ) -> None:
        folder = tmp_path / "d"
        write(folder, KEY)
        (folder / "notes.txt").write_text("the user's")  # added after mapdiag wrote it
        write_json(folder / "scores_exact.json", {"map": 0.5})
        record_entry(folder, "scores_exact.json")  # what `score` does
        write(folder, {"config": {"windows": 16}}, "new", overwrite=True)
        assert (folder / "notes.txt").read_text() == "the user's"
        assert not (folder / "scores_exact.json").exists()
        assert (folder / "maps.txt").read_text() == "new"
        assert "removing manifest.json, maps.txt, scores_exact.json" in caplog.text
        assert "notes.txt" not in read_json(folder / MANIFEST)["entries"]

    def test_a_check_that_failed_after_begin_leaves_nothing_to_refuse(self, tmp_path: Path) -> None:
        """Regression: a validation that failed after the run began left the folder marked
        "interrupted" of the bad configuration, so the corrected command was refused."""
        folder = tmp_path / "d"
        with pytest.raises(ValueError, match="bad value"):
            with open_run(folder, "detection", {"config": {"lr": -1}}) as run:
                run.begin()
                raise ValueError("bad value")
        write(folder, KEY)  # the corrected configuration, without --overwrite
        assert (folder / "maps.txt").read_text() == "maps"

    def test_an_interrupted_run_with_files_is_still_refused(self, tmp_path: Path) -> None:
        folder = tmp_path / "d"
        with pytest.raises(KeyboardInterrupt):
            with open_run(folder, "detection", KEY) as run:
                run.begin()
                (folder / "maps.txt").write_text("half")
                raise KeyboardInterrupt
        with pytest.raises(ConfigError, match="holds an interrupted detection of a different"):
            write(folder, {"config": {"windows": 16}})


class TestInputsApart:
    @pytest.mark.parametrize(
        ("out", "how"),
        [("data", "is"), ("data/s1/x", "is inside"), (".", "holds"), ("data/s1", "is")],
    )
    def test_an_output_overlapping_an_input_is_refused_before_anything_is_written(
        self, tmp_path: Path, out: str, how: str
    ) -> None:
        data = tmp_path / "data"
        (data / "s1").mkdir(parents=True)
        read = data if out in ("data", ".") else data / "s1"
        with pytest.raises(ConfigError, match=f"the output {how} the input"):
            check_apart(tmp_path / out, [read])
        with pytest.raises(ConfigError, match=f"the output {how} the input"):
            write(tmp_path / out, KEY, reads=[read])
        assert not (data / MANIFEST).exists() and not (data / ".lock").exists()

    def test_siblings_and_the_default_stacks_folder_are_fine(self, tmp_path: Path) -> None:
        data = tmp_path / "data"
        (data / "s1").mkdir(parents=True)
        check_apart(tmp_path / "out", [data])
        check_apart(data / "stacks" / "cpu", [data / "s1"])
        check_apart(tmp_path / "data-stacks", [data])  # a prefix is not a parent


class TestSimulate:
    @pytest.mark.parametrize("flags", [(), ("--overwrite",)])
    def test_simulate_never_deletes_a_users_dataset(
        self, tmp_path: Path, flags: tuple[str, ...], capsys: pytest.CaptureFixture[str]
    ) -> None:
        """Regression: `mapdiag simulate DIR` on a folder holding NCLT data under the NCLT
        dates deleted the user's scans (30 -> 0) and replaced their ground truth, exit 0."""
        data = user_nclt(tmp_path / "nclt")
        before = listing(data)
        argv = ["-q", "simulate", str(data), "--size", "tiny", "--seed", "0", *flags]
        assert main([*argv, "--no-progress"]) == 2
        assert "holds files mapdiag did not write" in capsys.readouterr().err
        assert listing(data) == before

    def test_a_world_keeps_what_the_user_added_when_simulated_again(
        self, tiny_world: Path, tmp_path: Path
    ) -> None:
        """The world's manifest lists the simulator's outputs only: a folder added beside them
        is left alone by a rewrite (here: another seed with overwrite)."""
        from toolkit.sim import simulate

        manifest = read_json(tiny_world / MANIFEST)
        assert manifest["kind"] == "simulated world" and manifest["complete"]
        assert {"sim", "ground_truth", "2012-01-22"} <= set(manifest["entries"])
        assert "stacks" not in manifest["entries"]  # preprocess wrote it afterwards
        world = tmp_path / "w"
        simulate(world, "tiny", seed=0, progress=False)
        (world / "mine").mkdir()
        (world / "mine" / "notes.txt").write_text("keep")
        simulate(world, "tiny", seed=1, progress=False, overwrite=True)
        assert (world / "mine" / "notes.txt").read_text() == "keep"
        assert read_json(world / "sim" / "config.json")["seed"] == 1
