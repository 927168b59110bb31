"""Training infrastructure shared by the classifier and the descriptor.

What every training run gets from here: one ``set_seed``; ``--device auto|cpu|cuda``;
``torchrun`` support (DistributedDataParallel, gloo on CPU, nccl on GPU) with the *global* batch
split over ranks, so 1 and N processes see the same samples per step; data order and
augmentation drawn from ``(seed, epoch)`` alone, so resuming at an epoch boundary reproduces an
uninterrupted run exactly; a progress bar with running losses; ``metrics.csv`` per epoch; an
atomic ``last`` checkpoint every epoch and a ``best`` one chosen on a validation metric, a tie
going to the later epoch: a validation at its ceiling (a descriptor's map-season R@1 of 1.0
from the first epochs) says nothing of the epochs that tie, and the later one has trained
longer (issue 17, the localization descriptor: the last of the tied epochs localized as well
or better in every run measured, by up to 7 points, than the first).

The run folder is a run folder (:mod:`toolkit.core.runfolder`) keyed by :func:`run_key` of the
checkpoint header (the comparable config, what the inputs must match, the training data's
content, the starting weights): training into a folder that holds a run -- finished or
interrupted -- needs ``resume`` (same key) or ``overwrite`` (start afresh); a run of another
key is refused by field unless ``overwrite``. Nothing, not even ``config.json``, is written
before these checks pass. The manifest is committed when training ends, and
:func:`check_trained` refuses a checkpoint of an unfinished or mixed run.

Divergence is not "best": after every epoch the losses and every tensor of the state are
checked; a NaN or an infinity stops training with :class:`~toolkit.core.errors.TrainingError`
(naming the run folder and the epoch) before anything of that epoch is written, so
``last.safetensors`` keeps the last good epoch and the run stays unfinished. ``--resume``
continues the same schedule: a run trained further than the epochs asked, or one whose
learning-rate schedule spans its total epochs (cosine: :attr:`Trainable.schedule_spans_epochs`)
resumed with another total, is refused -- it would end elsewhere than a fresh run of the same
key.
"""

from __future__ import annotations

import contextlib
import csv
import io
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np
import torch
import torch.distributed as torch_dist

from toolkit.core.config import check_fields, param
from toolkit.core.errors import ConfigError, TrainingError
from toolkit.core.io import write_json, write_text
from toolkit.core.runfolder import (
    Overwrite,
    Run,
    describe_difference,
    file_digest,
    fingerprint,
    key_difference,
    open_run,
)
from toolkit.learn.checkpoint import (  # TRAINING_KIND and check_trained are re-exported here
    TRAINING_KIND,
    load_checkpoint,
    read_header,
    save_checkpoint,
)
from toolkit.learn.checkpoint import check_trained as check_trained

# The process runtime lives in toolkit.learn.runtime; the trainers import it from here.
from toolkit.learn.runtime import Dist as Dist
from toolkit.learn.runtime import RunningMean as RunningMean
from toolkit.learn.runtime import all_reduce_mean as all_reduce_mean
from toolkit.learn.runtime import epoch_batches as epoch_batches
from toolkit.learn.runtime import epoch_generator as epoch_generator
from toolkit.learn.runtime import init_distributed as init_distributed
from toolkit.learn.runtime import resolve_device as resolve_device
from toolkit.learn.runtime import set_seed as set_seed

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = param(20, "passes over the training images", ">= 1")
    batch_size: int = param(32, "global batch size (split evenly over torchrun ranks)", ">= 1")
    seed: int = param(0, "seed of every random choice (init, order, augmentation)", ">= 0")
    device: Literal["auto", "cpu", "cuda"] = param("auto", "auto = cuda when present")
    threads: int = param(0, "torch CPU threads per process (0 = torch's default)", ">= 0")

    def __post_init__(self) -> None:
        check_fields(self)


#: What a training run writes in its folder, besides the manifest.
RUN_FILES = (
    "last.safetensors",
    "last.json",
    "best.safetensors",
    "best.json",
    "metrics.csv",
    "config.json",
)
#: Header fields that do not define the run: where things were, how it ran, what it found.
NOT_KEY = ("runtime", "stacks", "stack", "versions", "run", "pairs")

#: Training fields that may change between an interrupted run and its resumption (more
#: epochs, another device) without changing what is being trained.
RUNTIME_FIELDS = ("epochs", "device", "threads")


def split_runtime(resolved: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """A resolved model config (with a ``train`` section) -> (comparable part, runtime part).

    The comparable part goes into checkpoint headers and must match on ``--resume``. A
    ``weights`` file to start from (at any depth) is compared by its content
    (``sha256:<hex>``), its path kept in the runtime part: the same start reached by another
    path (a symlink, a moved folder) is the same run, new weights at the same path are not.
    """
    train = resolved.get("train", {})
    starts: dict[str, str] = {}
    comparable = _weights_by_content(
        {**resolved, "train": {k: v for k, v in train.items() if k not in RUNTIME_FIELDS}},
        starts,
    )
    runtime = {k: train[k] for k in RUNTIME_FIELDS if k in train}
    return comparable, {**runtime, "weights": starts} if starts else runtime


def _weights_by_content(
    config: dict[str, Any], starts: dict[str, str], at: str = ""
) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in config.items():
        name = f"{at}{key}"
        if isinstance(value, dict):
            out[key] = _weights_by_content(value, starts, f"{name}.")
        elif key == "weights" and isinstance(value, str) and Path(value).is_file():
            starts[name] = value
            out[key] = f"sha256:{file_digest(value)}"
        else:
            out[key] = value
    return out


def process_device(config: TrainConfig, dist: Dist | None = None) -> torch.device:
    device = resolve_device(config.device)
    if device.type == "cuda" and dist is not None and dist.active:
        return torch.device("cuda", dist.local_rank)
    return device


class Trainable(Protocol):
    """What :func:`fit` drives: one model's training, in epochs."""

    def state(self) -> dict[str, Any]:
        """Nested state dicts (models, optimizers, schedulers) to checkpoint."""

    def load_state(self, state: dict[str, Any]) -> None: ...

    def train_epoch(self, epoch: int, progress: bool) -> dict[str, float]:
        """One epoch; returns the mean training losses (this rank's)."""

    def validate(self) -> dict[str, float]:
        """Validation metrics on the validation split (never on test sessions)."""

    # Optional: ``schedule_spans_epochs: bool`` -- whether the learning-rate schedule is laid
    # out over the run's total epochs (cosine), so a resumption may not change the total.
    # Read with getattr; a task that does not say is taken to (``--resume`` then keeps epochs).


@dataclass
class FitResult:
    run_dir: Path
    best_path: Path
    last_path: Path
    best_epoch: int
    best_metric: float
    history: list[dict[str, float]]


def read_metrics(path: Path) -> list[dict[str, float]]:
    if not path.exists():
        return []
    with path.open() as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def write_metrics(path: Path, rows: list[dict[str, float]]) -> None:
    keys: list[str] = []
    for row in rows:
        keys += [k for k in row if k not in keys]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=keys)
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    write_text(path, buf.getvalue())


def run_key(header: dict[str, Any]) -> dict[str, Any]:
    """What defines a training run: its header without paths, runtime and findings."""
    return {k: v for k, v in header.items() if k not in NOT_KEY}


def _non_finite_state(state: Any, prefix: str = "") -> str | None:
    """The dotted name of the first floating-point tensor of a nested state holding a NaN or
    an infinity (None: every one is finite)."""
    if isinstance(state, torch.Tensor):
        finite = not state.is_floating_point() or bool(torch.isfinite(state).all())
        return None if finite else prefix
    items: Any = ()
    if isinstance(state, dict):
        items = state.items()
    elif isinstance(state, (list, tuple)):
        items = enumerate(state)
    for key, value in items:
        found = _non_finite_state(value, f"{prefix}.{key}" if prefix else str(key))
        if found is not None:
            return found
    return None


def divergence(losses: dict[str, float], state: dict[str, Any]) -> str | None:
    """What says an epoch diverged ("loss nan", "non-finite weights in model.fc.weight"), or
    None when its losses and every tensor of its state are finite."""
    for name, value in losses.items():
        if not np.isfinite(value):
            return f"{name} {value}"
    found = _non_finite_state(state)
    return None if found is None else f"non-finite weights in {found}"


def _check_start(run: Run, last_path: Path, resume: bool) -> None:
    """Refuse to start over a run without ``resume``, or to resume a run of another key."""
    holds = run.previous is not None or last_path.exists()
    if holds and not resume:
        state = "finished" if run.previous and run.previous.get("complete") else "interrupted"
        raise ConfigError(
            f"{run.folder}: holds a {state} training run; pass --resume to continue it or "
            "--overwrite to start afresh (or train elsewhere)"
        )
    if resume and run.previous is None and last_path.exists():  # a run from before manifests
        found = key_difference(run_key(read_header(last_path)), run.key)
        if found:
            raise ConfigError(
                f"{last_path}: --resume with another configuration than the checkpoint's "
                f"({describe_difference(found)}); pass --overwrite to start afresh"
            )


def _check_schedule(
    run: Run, last_path: Path, epochs: int, spans: bool, overwrite: Overwrite
) -> None:
    """Refuse to resume a run that would not end where a fresh run of ``epochs`` (the same
    key) ends: one trained further than ``epochs`` already, or one whose schedule spans its
    total epochs (``spans``) trained for another total. Under ``overwrite="stale"`` (a
    pipeline's own folder) such a run is replaced instead."""
    if not last_path.exists():
        return
    saved = read_header(last_path)
    was = (saved.get("runtime") or {}).get("epochs")
    if was is None or int(was) == epochs:
        return
    done = int(saved.get("epoch", -1)) + 1
    if done > epochs:
        why = f"has trained {done} epochs already, more than the {epochs} asked"
    elif spans:
        why = (
            f"was trained with epochs={was}; --resume continues the same schedule (its "
            f"learning rate follows epochs={was}, a fresh {epochs}-epoch run's does not)"
        )
    else:
        return
    if overwrite == "stale":
        log.info("%s: replacing the run there (it %s)", run.folder, why)
        for name in RUN_FILES:
            (run.folder / name).unlink(missing_ok=True)
        run.previous, run.done = None, False
        return
    raise ConfigError(
        f"{run.folder}: the run there {why}; train into a new --out or pass --overwrite "
        f"(or resume it with --train-epochs {was})"
    )


def fit(
    task: Trainable,
    run_dir: str | Path,
    *,
    epochs: int,
    select_metric: str,
    select_mode: Literal["max", "min"],
    header: dict[str, Any],
    dist: Dist | None = None,
    resume: bool = False,
    overwrite: Overwrite = False,
    resolved: dict[str, Any] | None = None,
    progress: bool = True,
    reads: Sequence[str | Path] = (),
) -> FitResult:
    """Train ``task`` for ``epochs`` with per-epoch checkpoints in ``run_dir`` (which may not
    be, hold or sit inside the training data ``reads``).

    ``run_dir/last.safetensors`` is written after every epoch and ``best.safetensors`` when
    ``select_metric`` (from :meth:`Trainable.validate`) improves or ties the best. With
    ``resume=True`` training continues after the last completed epoch and reaches the same
    weights as an uninterrupted run. A folder holding a run needs ``resume`` or ``overwrite``
    (module docstring); ``config.json`` (``resolved``, the full configuration, beside the header) is written only
    once the checks pass. Only rank 0 writes files.
    """
    dist = dist or Dist()
    run_dir = Path(run_dir)
    header = {**header, "run": fingerprint(run_key(header))}
    with contextlib.ExitStack() as stack:
        run = None
        if dist.is_main:
            opened = open_run(
                run_dir, TRAINING_KIND, run_key(header), overwrite=overwrite, reads=reads
            )
            run = stack.enter_context(opened)
            _check_start(run, run_dir / "last.safetensors", resume)
            spans = bool(getattr(task, "schedule_spans_epochs", True))
            _check_schedule(run, run_dir / "last.safetensors", epochs, spans, overwrite)
        if dist.active:
            torch_dist.barrier()  # rank 0 has checked (and perhaps emptied) the folder
        return _fit(
            task, run, run_dir, epochs, select_metric, select_mode, header, dist, resolved,
            progress,
        )  # fmt: skip


def _fit(
    task: Trainable,
    run: Run | None,
    run_dir: Path,
    epochs: int,
    select_metric: str,
    select_mode: Literal["max", "min"],
    header: dict[str, Any],
    dist: Dist,
    resolved: dict[str, Any] | None,
    progress: bool,
) -> FitResult:
    last_path, best_path = run_dir / "last.safetensors", run_dir / "best.safetensors"
    metrics_path = run_dir / "metrics.csv"
    start, best_epoch = 0, -1
    best = -np.inf if select_mode == "max" else np.inf
    history: list[dict[str, float]] = []
    if last_path.exists():
        states, saved = load_checkpoint(last_path)
        task.load_state(states)
        start = int(saved["epoch"]) + 1
        best, best_epoch = float(saved["best_metric"]), int(saved["best_epoch"])
        history = [r for r in read_metrics(metrics_path) if r["epoch"] < start]
        log.info("resuming %s after epoch %d/%d", run_dir, start, epochs)  # as shown below
    as_good = (lambda a, b: a >= b) if select_mode == "max" else (lambda a, b: a <= b)
    if run is not None and (start < epochs or not run.done):
        run.begin()
        write_json(run_dir / "config.json", {**header, "config": resolved or header["config"]})

    for epoch in range(start, epochs):
        t0 = time.perf_counter()
        losses = all_reduce_mean(task.train_epoch(epoch, progress and dist.is_main), dist)
        diverged = divergence(losses, task.state())
        if diverged is not None:
            raise TrainingError(_diverged(run_dir, epoch, epochs, diverged, last_path))
        val = task.validate()
        if select_metric not in val:
            raise ConfigError(f"validation returned {sorted(val)}, not {select_metric!r}")
        row = {"epoch": float(epoch), **losses, **val, "seconds": time.perf_counter() - t0}
        history.append(row)
        metric = val[select_metric]
        improved = bool(np.isfinite(metric)) and as_good(metric, best)  # a tie: the later epoch
        if improved:
            best, best_epoch = float(val[select_metric]), epoch
        if dist.is_main:
            meta = {
                **header,
                "epoch": epoch,
                "best_metric": best,
                "best_epoch": best_epoch,
                "select_metric": select_metric,
                "metrics": row,
            }
            state = task.state()
            if improved:
                save_checkpoint(best_path, {"model": state["model"]}, meta)
            save_checkpoint(last_path, state, meta)
            write_metrics(metrics_path, history)
        shown = ", ".join(f"{k} {v:.4g}" for k, v in row.items() if k != "epoch")
        log.info("epoch %d/%d: %s", epoch + 1, epochs, shown)
    if dist.active:
        torch_dist.barrier()
    if run is not None and run.begun:
        run.commit()
    if start >= epochs and last_path.exists():
        saved = read_header(last_path)
        best, best_epoch = float(saved["best_metric"]), int(saved["best_epoch"])
        history = read_metrics(metrics_path)
    return FitResult(run_dir, best_path, last_path, best_epoch, best, history)


def _diverged(run_dir: Path, epoch: int, epochs: int, what: str, last_path: Path) -> str:
    """The one line of a diverged epoch: where, when, what, what was kept, what to do."""
    kept = (
        f"{last_path.name} keeps epoch {epoch}/{epochs}, the last good one"
        if last_path.exists()
        else "no epoch finished before it"
    )
    return (
        f"{run_dir}: training diverged in epoch {epoch + 1}/{epochs} ({what}); nothing of "
        f"that epoch was saved and the run is left unfinished ({kept}); train again with a "
        "lower --lr (or check the data) with --overwrite or into a new --out"
    )
