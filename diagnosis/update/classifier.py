"""Updating the place classifier with a new season's selected images (seed 000's "DA").

The map's classifier is fine-tuned on a *replay* of its own map data (every
``replay_every``-th training image of its map session, so it keeps the places the new images
do not cover) plus the selected new images, for a few epochs, with the checkpoints, resume
and ``torchrun`` support of training (:func:`toolkit.learn.training.fit`). Two ways:

* ``trainable="all"``: the whole network, with mask augmentation and the batch-norm
  recompute (:class:`diagnosis.localizer.train_classifier.ClassifierTraining`);
* ``trainable="head"``: the head only, on body features cached once per image
  (:mod:`diagnosis.update.head`): an update costs seconds, not epochs of convolutions.

Checkpoints are chosen on the map's validation split only; the updated localizer is the
schedule's last epoch. The new season's evaluation half is never seen. ``from_scratch``
retrains a fresh network on the same data with the base schedule (the naive DA baseline).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from diagnosis.localizer.classifier import ClassifierConfig, ClassifierLocalizer
from diagnosis.localizer.maps import single_traversal_split
from diagnosis.localizer.protocol import place_columns
from diagnosis.localizer.train_classifier import ClassifierData, ClassifierTraining
from diagnosis.update.evaluate import localized
from diagnosis.update.head import HeadTraining, body_features, split_head
from toolkit.core.config import check_fields, from_dict, param, replace, to_dict
from toolkit.core.runfolder import fingerprint
from toolkit.image.preprocess import PreprocessResult
from toolkit.learn.checkpoint import CheckpointError, read_header
from toolkit.learn.splits import Splits, map_splits
from toolkit.learn.training import (
    FitResult,
    Trainable,
    fit,
    init_distributed,
    process_device,
    set_seed,
    split_runtime,
)

log = logging.getLogger(__name__)

#: Checkpoint header fields that belong to one training run, not to the model's inputs.
_PER_RUN = ("epoch", "best_metric", "best_epoch", "select_metric", "metrics", "update")


@dataclass(frozen=True)
class ClassifierUpdateConfig:
    trainable: Literal["head", "all"] = param(
        "head", "head: fine-tune the head on cached features; all: the whole network"
    )
    epochs: int = param(
        4, "fine-tuning epochs over the replay plus the selected new images", ">= 1"
    )
    lr: float = param(5e-3, "fine-tuning learning rate (cosine decay over the epochs)", "> 0")
    replay_every: int = param(2, "replay every k-th training image of the map session", ">= 1")
    new_repeat: int = param(2, "each selected new image appears this many times per epoch", ">= 1")
    from_scratch: bool = param(False, "retrain a fresh network instead (the baseline)")
    seed: int = param(0, "seed of the fine-tuning (order, augmentation, dropout)", ">= 0")
    device: Literal["auto", "cpu", "cuda"] = param("auto", "auto, cpu or cuda")

    def __post_init__(self) -> None:
        check_fields(self)


class ClassifierUpdater:
    """Updates of one map's classifier (holds its replay data and the feature cache).

    Args:
        stacks: the preprocessed sessions (the checkpoint's place list).
        checkpoint: the map's classifier (its header names its map session).
        config: how to update.
    """

    def __init__(
        self,
        stacks: PreprocessResult,
        checkpoint: str | Path,
        config: ClassifierUpdateConfig | None = None,
    ) -> None:
        self.stacks = stacks
        self.checkpoint = Path(checkpoint)
        self.config = config or ClassifierUpdateConfig()
        head = read_header(checkpoint)
        self.header = head
        if head.get("kind") != "classifier":
            raise CheckpointError(f"{checkpoint}: not a classifier checkpoint ({head.get('kind')})")
        self.map_session = str(head.get("map_session") or stacks.map_session)
        self.base = from_dict(ClassifierConfig, head["config"])
        stack = stacks.stacks[self.map_session]
        split = single_traversal_split(self.base.split, stack.traversals)
        own = map_splits(stack.traversals, stack.places >= 0, replace(split, train_every=1))
        self.replay = own.train[:: self.config.replay_every]
        self.val = own.val
        self._features: dict[str, torch.Tensor] = {}
        self._done: dict[str, np.ndarray] = {}
        self._model: torch.nn.Module | None = None

    def tuned_config(self) -> ClassifierConfig:
        """The classifier configuration the update trains with."""
        cfg = self.config
        train = replace(self.base.train, seed=cfg.seed, device=cfg.device)
        if cfg.from_scratch:  # the base's own schedule, epochs included
            epochs = int(self.header.get("runtime", {}).get("epochs", train.epochs))
            return replace(self.base, weights=None, train=replace(train, epochs=epochs))
        return replace(
            self.base,
            weights=str(self.checkpoint),
            lr=cfg.lr,
            lr_step_epochs=0,
            train=replace(train, epochs=cfg.epochs),
        )

    def data(self, new_session: str, selected: np.ndarray) -> ClassifierData:
        """Rows: the replay, the map's validation images, then the selected new images."""
        map_stack, new_stack = self.stacks.stacks[self.map_session], self.stacks.stacks[new_session]
        selected = np.asarray(selected, dtype=np.int64)
        if (new_stack.places[selected] < 0).any():
            raise ValueError("every selected new image needs a place class")
        own = np.concatenate([self.replay, self.val])
        images = torch.from_numpy(
            np.concatenate([map_stack.images[own], new_stack.images[selected]])
        )
        labels = torch.from_numpy(
            np.concatenate([map_stack.places[own], new_stack.places[selected]]).astype(np.int64)
        )
        n_replay, n_own = len(self.replay), len(own)
        new_rows = n_own + np.arange(len(selected))
        train = np.concatenate([np.arange(n_replay), np.tile(new_rows, self.config.new_repeat)])
        splits = Splits(train, np.arange(n_replay, n_own), np.zeros(0, dtype=np.int64))
        return ClassifierData(images, labels, splits, self.stacks.places)

    @property
    def frozen_body(self) -> bool:
        """True when updates train the head only (the body's features never change)."""
        return self.config.trainable == "head" and not self.config.from_scratch

    def _base_model(self) -> torch.nn.Module:
        if self._model is None:
            self._model = ClassifierLocalizer.load(self.checkpoint, "cpu").model.eval()
        return self._model

    def features(self, session: str, indices: np.ndarray) -> torch.Tensor:
        """Body features of stack images ``indices`` (each image computed once)."""
        indices = np.asarray(indices, dtype=np.int64)
        stack = self.stacks.stacks[session]
        done = self._done.setdefault(session, np.zeros(len(stack), dtype=bool))
        todo = np.unique(indices[~done[indices]])
        if len(todo):
            device = process_device(self.tuned_config().train)
            images = torch.from_numpy(np.asarray(stack.images[todo]))
            feats = body_features(self._base_model(), images, device)
            if session not in self._features:
                self._features[session] = torch.zeros((len(stack), *feats.shape[1:]))
            self._features[session][torch.from_numpy(todo)] = feats
            done[todo] = True
        return self._features[session][torch.from_numpy(indices)]

    def _task(self, new_session: str, selected: np.ndarray, data: ClassifierData) -> Trainable:
        tuned = self.tuned_config()
        dist = init_distributed(process_device(tuned.train))
        if not self.frozen_body:
            return ClassifierTraining(tuned, data, dist)
        features = torch.cat(
            [
                self.features(self.map_session, np.concatenate([self.replay, self.val])),
                self.features(new_session, selected),
            ]
        )
        return HeadTraining(ClassifierTraining(tuned, data, dist), features)

    @torch.no_grad()
    def localized(self, checkpoint: str | Path, session: str, indices: np.ndarray) -> np.ndarray:
        """bool ``[E]``: top-1 hits of an updated classifier on stack images ``indices``.

        With a frozen body the answers come from the cached features through the updated
        head: the same answers as the whole network, without re-running the body per update.
        """
        loc = ClassifierLocalizer.load(checkpoint, "cpu")
        if not self.frozen_body:
            return localized(loc, self.stacks.stacks[session], indices)
        _, head = split_head(loc.model)
        pred = head.eval()(self.features(session, indices)).argmax(1)
        columns = place_columns(loc.places, self.stacks.stacks[session].places[indices])
        return (pred == columns).numpy()

    def update(
        self, new_session: str, selected: np.ndarray, run_dir: str | Path, *, progress: bool = False
    ) -> FitResult:
        """Fine-tune on the replay + ``selected`` (int ``[S]`` stack indices of ``new_session``).

        Returns the fit result; ``last_path`` is the updated localizer. An interrupted
        update resumes from ``run_dir``; a finished one of the same images is not redone, and
        one of another selection or stack is replaced.
        """
        set_seed(self.config.seed)
        tuned = self.tuned_config()
        data = self.data(new_session, selected)
        task = self._task(new_session, selected, data)
        comparable, runtime = split_runtime(to_dict(tuned))
        # The map checkpoint's own record (inputs, places, data) carries over: the update
        # takes the same images and answers over the same places.
        inherited = {k: v for k, v in self.header.items() if k not in _PER_RUN}
        header = {
            **inherited,
            "kind": "classifier",
            "config": comparable,
            "runtime": runtime,
            "input_shape": list(data.images.shape[1:]),
            "map_session": self.map_session,
            "update": {
                "base": str(self.checkpoint.resolve()),
                "new_session": new_session,
                "selected": len(selected),
                # which images, of which stack: another selection (or a rebuilt stack) is
                # another run, never resumed from this one's checkpoint
                "selected_sha256": fingerprint(np.asarray(selected, dtype=np.int64).tolist()),
                "new_stack": self.stacks.stacks[new_session].content,
                "replay": len(self.replay),
                "config": to_dict(self.config),
            },
        }
        log.info(
            "classifier update (%s): %d replay + %d x %d new images of %s, %d epochs",
            self.config.trainable,
            len(self.replay),
            len(selected),
            self.config.new_repeat,
            new_session,
            tuned.train.epochs,
        )
        return fit(
            task,
            run_dir,
            epochs=tuned.train.epochs,
            select_metric="val_top1",
            select_mode="max",
            header=header,
            dist=init_distributed(process_device(tuned.train)),
            resume=True,
            overwrite="stale",  # run_dir is the update's own: another selection replaces it
            progress=progress,
        )
