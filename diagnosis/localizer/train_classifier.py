"""Training the classifier localizer on the map session (library function + Trainable).

``train_classifier(stacks, run_dir, config)`` is what ``mapdiag train-classifier`` and the
notebooks call. It trains on the map session's training traversals (mask augmentation always
on), chooses the checkpoint on the validation split, and never looks at the query sessions.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from diagnosis.localizer.classifier import ClassifierConfig, build_model
from toolkit.core.config import to_dict
from toolkit.core.errors import DatasetError
from toolkit.core.runfolder import Overwrite, file_digest
from toolkit.image.places import PlaceTable
from toolkit.image.preprocess import PreprocessResult, open_stacks
from toolkit.learn import augment
from toolkit.learn.inputs import stack_inputs
from toolkit.learn.splits import Splits, map_splits
from toolkit.learn.training import (
    Dist,
    FitResult,
    RunningMean,
    epoch_batches,
    epoch_generator,
    fit,
    init_distributed,
    process_device,
    set_seed,
    split_runtime,
)

log = logging.getLogger(__name__)


@dataclass
class ClassifierData:
    """The map session's images as in-memory tensors, split by traversal."""

    images: torch.Tensor  # uint8 [N, C, H, W]
    labels: torch.Tensor  # int64 [N]
    splits: Splits
    places: PlaceTable

    @classmethod
    def from_stacks(
        cls, stacks: PreprocessResult, config: ClassifierConfig, session: str | None = None
    ) -> ClassifierData:
        name = session or stacks.map_session
        if name not in stacks.stacks:
            raise DatasetError(f"{stacks.out}: no stack for session {name!r}")
        stack = stacks.stacks[name]
        valid = stack.places >= 0
        if not valid.any():
            raise DatasetError(f"{stack.path}: no map image lies in a place class")
        splits = map_splits(stack.traversals, valid, config.split)
        images = torch.from_numpy(np.array(stack.images))  # a writable in-memory copy
        labels = torch.from_numpy(stack.places.astype(np.int64))
        return cls(images, labels, splits, stacks.places)


class ClassifierTraining:
    """One training run of the place classifier (see :class:`toolkit.learn.training.Trainable`)."""

    def __init__(self, config: ClassifierConfig, data: ClassifierData, dist: Dist) -> None:
        self.config = config
        self.data = data
        self.dist = dist
        self.device = process_device(config.train, dist)
        _, c, h, w = data.images.shape
        self.shape = (int(c), int(h), int(w))
        self.model: nn.Module = build_model(config, c, len(data.places)).to(self.device)
        self.net: nn.Module = DistributedDataParallel(self.model) if dist.active else self.model
        params = self.model.parameters()
        if config.optimizer == "sgd":
            self.optimizer: torch.optim.Optimizer = torch.optim.SGD(
                params, lr=config.lr, momentum=config.momentum, weight_decay=config.weight_decay
            )
        else:
            self.optimizer = torch.optim.AdamW(
                params, lr=config.lr, weight_decay=config.weight_decay
            )
        epochs = config.train.epochs
        #: Cosine decay is laid out over the total epochs: ``--resume`` may not change them.
        self.schedule_spans_epochs = config.lr_step_epochs <= 0
        self.scheduler: torch.optim.lr_scheduler.LRScheduler = (
            torch.optim.lr_scheduler.StepLR(self.optimizer, config.lr_step_epochs, gamma=0.5)
            if config.lr_step_epochs > 0
            else torch.optim.lr_scheduler.CosineAnnealingLR(self.optimizer, T_max=epochs)
        )
        self.loss = nn.CrossEntropyLoss()

    def state(self) -> dict[str, Any]:
        return {
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
        }

    def load_state(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])

    def batch(self, index: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        idx = torch.from_numpy(self.data.splits.train[index])
        x = self.data.images[idx].to(self.device, torch.float32) / 255.0
        return x, self.data.labels[idx].to(self.device)

    def train_epoch(self, epoch: int, progress: bool) -> dict[str, float]:
        from tqdm.auto import tqdm

        cfg = self.config.train
        torch.manual_seed(cfg.seed * 7919 + epoch)
        order_gen = epoch_generator(cfg.seed, epoch, stream=0)
        aug_gen = epoch_generator(cfg.seed, epoch, stream=1)
        n = len(self.data.splits.train)
        batches = list(epoch_batches(n, cfg.batch_size, order_gen, self.dist))
        share = cfg.batch_size // self.dist.world_size
        mine = slice(self.dist.rank * share, (self.dist.rank + 1) * share)
        self.net.train()
        running = RunningMean()
        bar = tqdm(batches, desc=f"classifier epoch {epoch + 1}", disable=not progress, leave=False)
        for index in bar:
            params = augment.draw(self.config.augment, cfg.batch_size, *self.shape[1:], aug_gen)
            x, y = self.batch(index)
            x = augment.apply(x, params[mine])
            logits = self.net(x)
            loss = self.loss(logits, y)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            acc = (logits.argmax(1) == y).float().mean()
            running.update({"loss": loss.item(), "train_top1": acc.item()})
            bar.set_postfix({k: f"{v:.3f}" for k, v in running.means().items()})
        self.scheduler.step()
        self.recompute_batch_norm(epoch)
        return {**running.means(), "lr": float(self.optimizer.param_groups[0]["lr"])}

    @torch.no_grad()
    def recompute_batch_norm(self, epoch: int) -> None:
        """Batch-norm statistics of the final weights over the whole (augmented) training set.

        Why: the running averages trail weights that moved during the epoch; with few steps
        (a small map) the lag alone collapsed held-out accuracy to chance. One extra forward
        pass (every rank over every image, so ranks agree) makes the statistics exact.
        """
        norms = [m for m in self.model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
        if not norms:
            return
        momenta = [m.momentum for m in norms]
        for m in norms:
            m.reset_running_stats()
            m.momentum = None  # cumulative average over the pass
        self.model.train()
        gen = epoch_generator(self.config.train.seed, epoch, stream=2)
        n, size = len(self.data.splits.train), self.config.train.batch_size
        for start in range(0, n, size):
            index = np.arange(start, min(start + size, n))
            params = augment.draw(self.config.augment, len(index), *self.shape[1:], gen)
            x, _ = self.batch(index)
            self.model(augment.apply(x, params))
        for m, momentum in zip(norms, momenta):
            m.momentum = momentum

    @torch.no_grad()
    def top1(self, indices: np.ndarray) -> float:
        self.model.eval()
        correct = 0
        for start in range(0, len(indices), 256):
            idx = torch.from_numpy(indices[start : start + 256])
            x = self.data.images[idx].to(self.device, torch.float32) / 255.0
            pred = self.model(x).argmax(1).cpu()
            correct += int((pred == self.data.labels[idx]).sum())
        return correct / max(len(indices), 1)

    def validate(self) -> dict[str, float]:
        return {"val_top1": self.top1(self.data.splits.val)}


def train_classifier(
    stacks: str | Path | PreprocessResult,
    run_dir: str | Path,
    config: ClassifierConfig | None = None,
    *,
    session: str | None = None,
    resume: bool = False,
    overwrite: Overwrite = False,
    progress: bool = True,
) -> FitResult:
    """Train the place classifier on ``stacks`` (a preprocess output) into ``run_dir``.

    ``session`` trains on another session than the stacks' map session (a map update:
    start from a trained model with ``config.weights``); the place list stays the stacks'.
    A ``run_dir`` holding a run needs ``resume`` (continue it) or ``overwrite`` (start
    afresh); see :func:`toolkit.learn.training.fit`. The checkpoints record what their input images
    must match (:mod:`toolkit.learn.inputs`). Returns the fit result; ``run_dir/best.safetensors``
    is the localizer (:meth:`diagnosis.localizer.classifier.ClassifierLocalizer.load`). Runs unchanged
    under ``torchrun``.
    """
    config = config or ClassifierConfig()
    if config.train.threads:
        torch.set_num_threads(config.train.threads)
    set_seed(config.train.seed)
    stacks = stacks if isinstance(stacks, PreprocessResult) else open_stacks(stacks)
    data = ClassifierData.from_stacks(stacks, config, session)
    dist = init_distributed(process_device(config.train))
    task = ClassifierTraining(config, data, dist)
    log.info(
        "classifier: %d places, %d train / %d val / %d test map images, input %s",
        len(data.places),
        len(data.splits.train),
        len(data.splits.val),
        len(data.splits.test),
        task.shape,
    )
    comparable, runtime = split_runtime(to_dict(config))
    name = session or stacks.map_session
    stack = stacks.stacks[name]
    header = {
        "kind": "classifier",
        "config": comparable,
        "runtime": {**runtime, "world_size": dist.world_size},
        "input_shape": list(task.shape),
        "inputs": stack_inputs(stack, data.places),
        "training_data": {"session": name, "stack": stack.content},
        "weights": file_digest(config.weights) if config.weights else None,
        "stacks": str(stacks.out),
        "map_session": name,
        **data.places.to_header(),
    }
    return fit(
        task,
        run_dir,
        epochs=config.train.epochs,
        select_metric="val_top1",
        select_mode="max",
        header=header,
        dist=dist,
        resume=resume,
        overwrite=overwrite,
        resolved=to_dict(config),
        progress=progress,
        reads=[stacks.out],
    )
