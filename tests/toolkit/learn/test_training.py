"""Training faults (issue 15): a diverged epoch is never "best", and ``--resume`` never claims a
fresh run's key for other weights. A toy task drives :func:`toolkit.learn.training.fit` in
milliseconds; the classifier on synthetic stacks checks the real schedules."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch

from tests.fixtures.training import Toy, run
from toolkit.core.errors import ConfigError, TrainingError
from toolkit.core.io import read_json
from toolkit.learn.checkpoint import (
    CheckpointError,
    load_checkpoint,
    read_header,
)
from toolkit.learn.training import check_trained


@pytest.mark.parametrize(
    ("scores", "best"),
    [
        ([0.9, 1.0, 1.0, 1.0], 3),  # a validation at its ceiling: the latest of the tied epochs
        ([0.9, 1.0, 0.95, 1.0], 3),
        ([0.9, 1.0, 0.95, 0.97], 1),  # a strictly better epoch stays best
    ],
)
def test_a_tie_for_best_goes_to_the_later_epoch(
    tmp_path: Path, scores: list[float], best: int
) -> None:
    result = run(Toy(4, scores=scores), tmp_path / "run", 4)
    assert (result.best_epoch, result.best_metric) == (best, 1.0)
    assert read_header(tmp_path / "run" / "best.safetensors")["epoch"] == best


class TestDivergence:
    @pytest.mark.parametrize(
        ("how", "named"), [("loss", "loss nan"), ("weights", "non-finite weights in model.bias")]
    )
    def test_a_diverged_epoch_stops_training_and_is_never_best(
        self, tmp_path: Path, how: str, named: str
    ) -> None:
        """Regression: `train-classifier --lr nan` committed a checkpoint of NaNs as "best val
        top-1 0.211", and `detect` then reported top-1 1.000."""
        folder = tmp_path / "run"
        with pytest.raises(TrainingError) as err:
            run(Toy(4, diverge_at=2, how=how), folder, 4)
        message = str(err.value)
        assert "\n" not in message
        assert message.startswith(f"{folder}: training diverged in epoch 3/4 ({named})")
        assert "last.safetensors keeps epoch 2/4" in message and "--overwrite" in message
        # The last good epoch is kept, nothing of the diverged one is best.
        assert read_header(folder / "last.safetensors")["epoch"] == 1
        assert read_header(folder / "best.safetensors")["epoch"] == 1
        states, _ = load_checkpoint(folder / "last.safetensors")
        assert all(bool(torch.isfinite(v).all()) for v in states["model"].values())
        assert [int(r["epoch"]) for r in _metrics(folder)] == [0, 1]
        # ... and the run is not finished: its best checkpoint is not taken for a result.
        assert read_json(folder / "manifest.json")["complete"] is False
        with pytest.raises(CheckpointError, match="unfinished training run"):
            check_trained(folder / "best.safetensors")

    def test_a_first_epoch_that_diverges_writes_no_checkpoint(self, tmp_path: Path) -> None:
        with pytest.raises(TrainingError, match=r"epoch 1/2 \(loss nan\).*no epoch finished"):
            run(Toy(2, diverge_at=0), tmp_path / "run", 2)
        assert not (tmp_path / "run" / "best.safetensors").exists()
        assert not (tmp_path / "run" / "last.safetensors").exists()

    def test_the_classifier_diverging_is_one_error(self, stacks: Path, tmp_path: Path) -> None:
        from diagnosis.localizer.train_classifier import train_classifier

        with pytest.raises(TrainingError, match="training diverged in epoch 1/2"):
            train_classifier(stacks, tmp_path / "run", tiny(lr=1e30), progress=False)
        assert not (tmp_path / "run" / "best.safetensors").exists()


def _metrics(folder: Path) -> list[dict[str, float]]:
    from toolkit.learn.training import read_metrics

    return read_metrics(folder / "metrics.csv")


class TestResumeSchedule:
    def test_resume_may_not_change_a_schedule_that_spans_the_epochs(self, tmp_path: Path) -> None:
        """Regression: `--resume --train-epochs 2` on a finished 1-epoch run claimed the key of
        a fresh 2-epoch run with other weights (the cosine schedule restarted)."""
        folder = tmp_path / "run"
        run(None, folder, 1)
        before = (folder / "last.safetensors").read_bytes()
        with pytest.raises(ConfigError) as err:
            run(None, folder, 2, resume=True)
        assert str(err.value) == (
            f"{folder}: the run there was trained with epochs=1; --resume continues the same "
            "schedule (its learning rate follows epochs=1, a fresh 2-epoch run's does not); "
            "train into a new --out or pass --overwrite (or resume it with --train-epochs 1)"
        )
        assert (folder / "last.safetensors").read_bytes() == before
        assert read_json(folder / "manifest.json")["complete"] is True

    def test_a_run_trained_further_is_not_passed_off_as_a_shorter_one(self, tmp_path: Path) -> None:
        run(Toy(2, spans=False), tmp_path / "run", 2)
        with pytest.raises(ConfigError, match="has trained 2 epochs already, more than the 1"):
            run(Toy(1, spans=False), tmp_path / "run", 1, resume=True)

    def test_a_pipelines_own_folder_is_retrained_instead(self, tmp_path: Path) -> None:
        """Under overwrite="stale" (the demo's, an update's own folder) the run is replaced:
        the result is the fresh run's, not a restarted schedule's."""
        run(None, tmp_path / "run", 1)
        resumed = run(None, tmp_path / "run", 2, resume=True, overwrite="stale")
        fresh = run(None, tmp_path / "fresh", 2)
        assert [r["epoch"] for r in resumed.history] == [0.0, 1.0]
        assert _weights(resumed.last_path) == _weights(fresh.last_path)

    def test_the_classifier_never_gives_one_key_two_weights(
        self, stacks: Path, tmp_path: Path
    ) -> None:
        """A finished 1-epoch run resumed with 2 epochs vs a fresh 2-epoch run: refused under
        cosine decay; allowed under step decay, where it reaches the fresh run's weights."""
        from diagnosis.localizer.train_classifier import train_classifier

        for step in (0, 1):  # 0: cosine over the epochs; 1: halve every epoch
            one = tiny(lr_step_epochs=step, train={**TRAIN, "epochs": 1})
            two = tiny(lr_step_epochs=step, train={**TRAIN, "epochs": 2})
            fresh = train_classifier(stacks, tmp_path / f"fresh{step}", two, progress=False)
            train_classifier(stacks, tmp_path / f"cut{step}", one, progress=False)
            try:
                resumed = train_classifier(
                    stacks, tmp_path / f"cut{step}", two, resume=True, progress=False
                )
            except ConfigError as exc:
                assert step == 0 and "was trained with epochs=1" in str(exc)
                continue
            assert step == 1, "a resumed cosine run must be refused"
            same_key = _key(fresh.run_dir) == _key(resumed.run_dir)
            assert not same_key or _weights(fresh.last_path) == _weights(resumed.last_path)
            assert same_key

    def test_a_start_is_its_weights_not_their_path(self, stacks: Path, tmp_path: Path) -> None:
        """Regression: a fine-tune keyed by its base's path was retrained (and its finished run
        replaced) when the same base was reached through a symlinked folder."""
        import shutil

        from diagnosis.localizer.train_classifier import train_classifier

        def fine_tune(start: Path) -> Any:
            config = tiny(weights=str(start), train={**TRAIN, "epochs": 1})
            return train_classifier(stacks, tmp_path / "tuned", config, resume=True,
                                    progress=False)  # fmt: skip

        for seed in (0, 7):
            one = tiny(train={**TRAIN, "epochs": 1, "seed": seed})
            train_classifier(stacks, tmp_path / f"base{seed}", one, progress=False)
        shutil.copytree(tmp_path / "base0", tmp_path / "start")
        (tmp_path / "link").symlink_to(tmp_path / "start")
        first = fine_tune(tmp_path / "start" / "best.safetensors")
        stamp = first.best_path.stat().st_mtime_ns
        again = fine_tune(tmp_path / "link" / "best.safetensors")
        assert again.best_path.stat().st_mtime_ns == stamp  # reused, not retrained
        header = read_header(again.best_path)
        assert header["config"]["weights"].startswith("sha256:")
        assert header["runtime"]["weights"] == {
            "weights": str(tmp_path / "start" / "best.safetensors")
        }
        # other weights at the same path: another start, not the finished run
        shutil.rmtree(tmp_path / "start")
        shutil.copytree(tmp_path / "base7", tmp_path / "start")
        with pytest.raises(ConfigError, match="weights"):
            fine_tune(tmp_path / "start" / "best.safetensors")


def test_a_nested_start_is_compared_by_content(tmp_path: Path) -> None:
    """The descriptor's backbone weights (``model.weights``) the same way as a classifier's."""
    from toolkit.learn.training import split_runtime

    (tmp_path / "a.pt").write_bytes(b"one")
    (tmp_path / "b.pt").write_bytes(b"one")
    (tmp_path / "c.pt").write_bytes(b"two")

    def split(path: str) -> Any:
        return split_runtime({"model": {"weights": path}, "train": {"epochs": 3, "lr": 0.1}})

    (same, runtime), (twin, _), (other, _) = (split(str(tmp_path / f"{n}.pt")) for n in "abc")
    assert same == twin != other
    assert same["train"] == {"lr": 0.1} and runtime["epochs"] == 3
    assert runtime["weights"] == {"model.weights": str(tmp_path / "a.pt")}
    assert split("")[0]["model"]["weights"] == ""  # no start: nothing to compare


def _key(folder: Path) -> Any:
    return read_json(folder / "manifest.json")["fingerprint"]


def _weights(path: Path) -> dict[str, list[float]]:
    states, _ = load_checkpoint(path)
    return {k: v.flatten().tolist() for k, v in states["model"].items()}


TRAIN = {"epochs": 2, "batch_size": 16, "device": "cpu", "threads": 1}


def tiny(**changes: Any) -> Any:
    from diagnosis.localizer.classifier import ClassifierConfig
    from toolkit.core.config import from_dict

    base = {"width": 8, "norm": "group", "dropout": 0.0, "augment": {"mask_sides": [8, 16]}}
    return from_dict(ClassifierConfig, {**base, "train": TRAIN, **changes})


@pytest.fixture(scope="module")
def stacks(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tests.synthetic import synthetic_stacks

    return synthetic_stacks(tmp_path_factory.mktemp("stacks"), per_place=10)
