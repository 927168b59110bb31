"""End to end on the tiny world: models refuse images they were not made for, detections and
training runs are never silently replaced, mixed or half-written (toolkit.core.runfolder,
toolkit.learn.inputs)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from diagnosis.cli import main
from toolkit.core.io import read_json

MAP, LIVE = "2012-01-22", "2012-03-31"


@pytest.fixture(scope="module")
def stacks(tiny_stacks: Path) -> Path:
    return tiny_stacks


@pytest.fixture(scope="module")
def run_dir(tiny_classifier_run: Path) -> Path:
    return tiny_classifier_run


@pytest.fixture(scope="module")
def other(tiny_world: Path, tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """Stacks of the map and live sessions preprocessed otherwise, by name."""
    root = tmp_path_factory.mktemp("other")

    def make(name: str, *flags: str) -> Path:
        out = root / name
        argv = ["-q", "preprocess", str(tiny_world), "--out", str(out), "--sessions", MAP, LIVE]
        assert main([*argv, *flags, "--no-progress"]) == 0
        return out

    return make


def detect(stacks: Path, run_dir: Path, out: Path, *flags: str) -> int:
    return main(
        ["-q", "detect", str(stacks), "--live", LIVE, "--checkpoint",
         str(run_dir / "best.safetensors"), "--out", str(out), "--live-every", "10",
         "--wfm-windows", "4", "--device", "cpu", "--no-progress", *flags]
    )  # fmt: skip


def train(stacks: Path, run_dir: Path, *flags: str) -> int:
    return main(
        ["-q", "train-classifier", str(stacks), "--out", str(run_dir), "--train-epochs", "2",
         "--width", "8", "--train-device", "cpu", "--no-progress", *flags]
    )  # fmt: skip


def one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


class TestModelInputs:
    @pytest.mark.parametrize(
        ("name", "flags", "message"),
        [
            ("r03", ("--resolution-m", "0.3"), "bev.resolution_m 0.6 (preset cpu), but {s} has 0.3"),
            ("s64", ("--size", "64"), "shape [1, 128, 128], but {s} has [1, 64, 64]"),
            ("c20", ("--places-cell-m", "20", "--places-min-images", "5"),
             "places.cell_m 40.0, but {s} has 20.0"),
        ],
    )  # fmt: skip
    def test_detect_refuses_images_the_model_was_not_made_for(
        self,
        run_dir: Path,
        other,  # type: ignore[no-untyped-def]
        tmp_path: Path,
        capsys: pytest.CaptureFixture[str],
        name: str,
        flags: tuple[str, ...],
        message: str,
    ) -> None:
        """Regression: stacks at 0.3 m were accepted by a 0.6 m classifier (rc 0, top-1 0.23
        instead of 0.69); stacks of another image size or place grid died with a traceback.
        Now: one line naming the checkpoint, the field and both values, exit status 2."""
        stacks = other(name, *flags)
        assert detect(stacks, run_dir, tmp_path / "det") == 2
        err = one_line(capsys)
        assert str(run_dir / "best.safetensors") in err
        assert message.format(s=stacks / LIVE) in err
        assert not (tmp_path / "det").exists()  # refused before anything was written

    def test_localize_and_resume_refuse_them_too(
        self,
        run_dir: Path,
        other,
        capsys: pytest.CaptureFixture[str],  # type: ignore[no-untyped-def]
    ) -> None:
        """Regression: `localize` and `train-classifier --resume` took 0.3 m stacks with a
        0.6 m run (the resume trained on, rc 0)."""
        stacks = other("r03", "--resolution-m", "0.3")
        ckpt = run_dir / "best.safetensors"
        argv = ["-q", "localize", str(stacks), "--classifier", str(ckpt), "--device", "cpu"]
        assert main(argv) == 2
        assert "bev.resolution_m 0.6" in one_line(capsys)
        before = (run_dir / "last.safetensors").stat().st_mtime_ns
        assert train(stacks, run_dir, "--resume", "--train-epochs", "3") == 2
        assert "inputs.bev.resolution_m 0.6 there, 0.3 asked" in one_line(capsys)
        assert (run_dir / "last.safetensors").stat().st_mtime_ns == before


class TestDetectionFolders:
    def test_another_configuration_is_refused_and_overwrite_clears_old_scores(
        self, stacks: Path, run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
    ) -> None:
        """Regression: `detect` into a folder of another configuration replaced it silently
        and left the old scores_*.json beside the new maps."""
        out = tmp_path / "det"
        assert detect(stacks, run_dir, out) == 0
        argv = ["-q", "score", str(out), "--stacks", str(stacks), "--no-progress"]
        assert main(argv) == 0
        maps = (out / "maps.npy").read_bytes()
        capsys.readouterr()
        assert detect(stacks, run_dir, out, "--wfm-windows", "6") == 2
        assert "holds a detection of a different configuration (config.wfm.windows 4 there, " \
               "6 asked); pass --overwrite" in one_line(capsys)  # fmt: skip
        assert (out / "maps.npy").read_bytes() == maps
        assert detect(stacks, run_dir, out, "--wfm-windows", "6", "--overwrite") == 0
        assert not list(out.glob("scores_*.json"))
        assert read_json(out / "detection.json")["config"]["wfm"]["windows"] == 6

    def test_the_same_detection_is_reused(
        self, stacks: Path, run_dir: Path, tmp_path: Path
    ) -> None:
        out = tmp_path / "det"
        assert detect(stacks, run_dir, out) == 0
        stamp = (out / "maps.npy").stat().st_mtime_ns
        assert detect(stacks, run_dir, out) == 0
        assert (out / "maps.npy").stat().st_mtime_ns == stamp

    def test_a_detect_killed_mid_write_is_refused_by_score(
        self,
        stacks: Path,
        run_dir: Path,
        tmp_path: Path,
        capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch,
    ) -> None:
        """Regression: a `detect` killed mid-write left maps from the new run beside ranks,
        windows and detection.json from the old one, and `score` accepted the mix (rc 0)."""
        import diagnosis.change.detect as module

        out = tmp_path / "det"
        assert detect(stacks, run_dir, out) == 0
        real = module.write_npy

        def dying(path: Path, array: object) -> Path:
            if Path(path).name == "windows.npy":
                raise KeyboardInterrupt  # killed after maps.npy and image_ids.npy
            return real(path, array)  # type: ignore[arg-type]

        monkeypatch.setattr(module, "write_npy", dying)
        assert detect(stacks, run_dir, out, "--wfm-windows", "6", "--overwrite") == 130
        monkeypatch.undo()
        capsys.readouterr()
        argv = ["-q", "score", str(out), "--stacks", str(stacks), "--no-progress"]
        assert main(argv) == 2
        assert f"{out}: incomplete detection: its writer was interrupted" in one_line(capsys)

    def test_score_refuses_other_stacks_than_the_detections(
        self,
        stacks: Path,
        run_dir: Path,
        other,  # type: ignore[no-untyped-def]
        tmp_path: Path,
        capsys: pytest.CaptureFixture[str],
    ) -> None:
        """Regression: `score --stacks` of other stacks scored the maps against the truths of
        other images under the same ids (rc 0)."""
        out = tmp_path / "det"
        assert detect(stacks, run_dir, out) == 0
        capsys.readouterr()
        r03 = other("r03", "--resolution-m", "0.3")
        assert main(["-q", "score", str(out), "--stacks", str(r03), "--no-progress"]) == 2
        assert f"{r03 / LIVE}: not the live stack this detection was made on" in one_line(capsys)


class TestTrainingRuns:
    def test_a_finished_run_is_not_replaced_without_resume(
        self, stacks: Path, run_dir: Path, capsys: pytest.CaptureFixture[str]
    ) -> None:
        """Regression: training into a finished run without --resume silently replaced
        best.safetensors."""
        best = (run_dir / "best.safetensors").read_bytes()
        assert train(stacks, run_dir) == 2
        assert "holds a finished training run; pass --resume to continue it or --overwrite" \
            in one_line(capsys)  # fmt: skip
        assert (run_dir / "best.safetensors").read_bytes() == best

    def test_a_refused_resume_writes_nothing(
        self, stacks: Path, run_dir: Path, capsys: pytest.CaptureFixture[str]
    ) -> None:
        """Regression: a --resume refused for a changed setting had already rewritten
        config.json."""
        config = (run_dir / "config.json").read_text()
        assert train(stacks, run_dir, "--resume", "--lr", "0.5") == 2
        assert "config.lr 0.01 there, 0.5 asked" in one_line(capsys)
        assert (run_dir / "config.json").read_text() == config
        assert json.loads(config)["config"]["lr"] == 0.01
