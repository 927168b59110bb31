"""Fine-tuning only a classifier's head on cached body features (the cheap update).

The body (every layer up to the head) is frozen in evaluation mode, so its output for an
image never changes: it is computed once per image and cached, and each update trains only
the head on those features, at a few thousand images per second on a CPU. Without the body
in the loop there is no mask augmentation (it acts on images); the head sees unmasked
images, which is what localization after the update is measured on. Same checkpoints,
resume and ``torchrun`` rules as full training (:func:`toolkit.learn.training.fit`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torchvision
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from diagnosis.localizer.classifier import SmallCNN
from diagnosis.localizer.train_classifier import ClassifierTraining
from toolkit.core.errors import ConfigError
from toolkit.learn.runtime import INFERENCE_BATCH
from toolkit.learn.training import RunningMean, epoch_batches, epoch_generator


def split_head(model: nn.Module) -> tuple[nn.Module, nn.Module]:
    """``(body, head)`` of a classifier network (``head(body(x)) == model(x)``)."""
    if isinstance(model, SmallCNN):
        return model.features, model.head
    if isinstance(model, torchvision.models.ResNet):
        return nn.Sequential(*list(model.children())[:-1], nn.Flatten()), model.fc
    if isinstance(model, torchvision.models.VGG):
        return nn.Sequential(model.features, model.avgpool, nn.Flatten()), model.classifier
    raise ConfigError(f"no known head for a {type(model).__name__} network")


@torch.no_grad()
def body_features(
    model: nn.Module,
    images: torch.Tensor,
    device: torch.device,
    batch_size: int = INFERENCE_BATCH,
) -> torch.Tensor:
    """float32 features (CPU) of uint8 images ``[N, C, H, W]`` through the frozen body."""
    body, _ = split_head(model)
    body.to(device).eval()
    out = [
        body(images[s : s + batch_size].to(device, torch.float32) / 255.0).cpu()
        for s in range(0, len(images), batch_size)
    ]
    return torch.cat(out) if out else torch.zeros(0)


class HeadTraining:
    """Head-only training on cached features (see :class:`toolkit.learn.training.Trainable`).

    It borrows the network, optimizer and scheduler of a full training run (so checkpoints
    have one layout), freezes the body and feeds the head the cached features.

    Args:
        full: the whole-network training of the same configuration and data.
        features: float32 ``[N, ...]`` body features of ``full.data.images`` (same rows).
    """

    def __init__(self, full: ClassifierTraining, features: torch.Tensor) -> None:
        self.full = full
        self.config = full.config
        self.dist = full.dist
        self.device = full.device
        self.model = full.model
        body, self.head = split_head(self.model)
        body.eval().requires_grad_(False)  # no gradient, so the optimizer leaves it alone
        self.features = features
        self.labels, self.splits = full.data.labels, full.data.splits
        self.net: nn.Module = DistributedDataParallel(self.head) if self.dist.active else self.head
        self.optimizer = full.optimizer
        self.scheduler = full.scheduler
        self.loss = full.loss

    def state(self) -> dict[str, Any]:
        return self.full.state()

    def load_state(self, state: dict[str, Any]) -> None:
        self.full.load_state(state)

    def train_epoch(self, epoch: int, progress: bool) -> dict[str, float]:
        cfg = self.config.train
        torch.manual_seed(cfg.seed * 7919 + epoch)  # dropout
        gen = epoch_generator(cfg.seed, epoch, stream=0)
        rows = self.splits.train
        batch = min(cfg.batch_size, len(rows) - len(rows) % self.dist.world_size)
        self.head.train()
        running = RunningMean()
        for index in epoch_batches(len(rows), batch, gen, self.dist):
            idx = torch.from_numpy(rows[index])
            x = self.features[idx].to(self.device)
            y = self.labels[idx].to(self.device)
            logits = self.net(x)
            loss = self.loss(logits, y)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            running.update(
                {"loss": loss.item(), "train_top1": (logits.argmax(1) == y).float().mean().item()}
            )
        self.scheduler.step()
        return {**running.means(), "lr": float(self.optimizer.param_groups[0]["lr"])}

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        self.head.eval()
        idx = torch.from_numpy(np.asarray(self.splits.val))
        if len(idx) == 0:
            return {"val_top1": float("nan")}
        pred = self.head(self.features[idx].to(self.device)).argmax(1).cpu()
        return {"val_top1": float((pred == self.labels[idx]).float().mean())}
