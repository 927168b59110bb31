"""Training the ConLocGAN-style descriptor (seed 002, III-B) on the map session.

``train_descriptor(stacks, run_dir, config)`` is what ``mapdiag train-descriptor`` and the
notebooks call (its configuration and presets: :mod:`retrieval.train_config`; the splits,
pairs and pair augmentation: :mod:`retrieval.training_data`; the validation metric:
:mod:`retrieval.validation`). Per step (:meth:`DescriptorTraining.step`):

1. gather this rank's share of a global batch of training images and their candidate matches
   (:mod:`retrieval.pairs`; one random candidate per image and epoch) from the stack;
2. mask-augment both members (:mod:`toolkit.learn.augment`, drawn for the global batch and sliced),
   so masked queries of unchanged regions still retrieve;
3. ``G`` embeds both (one Siamese forward);
4. ``D`` step (``losses = full``): ``D`` learns to tell the originals' taps from the
   candidates' (eq. (8)), on detached taps;
5. ``G`` step: ``L_self`` over the whole global batch (descriptors gathered from every rank
   with gradients), ``lambda_desc L_desc``, ``lambda_adv L_adv`` against the updated ``D``.

Under ``torchrun`` ``G`` and ``D`` are DistributedDataParallel. Every loss is a mean over this
rank's equal share, so DDP's gradient average is the single-process gradient: for
``L_self`` the backward of ``torch.distributed.nn.functional.all_gather`` *sums* over ranks the
gradients that reach each rank's descriptors, and ``(1/W) sum_r dL_r/dtheta`` is then exactly
``d/dtheta`` of the global mean. Nothing needs rescaling; a test checks 1 vs 2 processes.

The checkpoint is chosen on recall@1 at ``val_radius_m`` (seed 002 IV-C: recall@1 at 5 m) of
the validation split against the training images; query sessions are never used.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from retrieval.descriptor import build_descriptor, build_discriminator
from retrieval.embed import DESCRIPTOR_KIND, embed_stack
from retrieval.losses import (
    contrastive_loss,
    descriptor_loss,
    discriminator_loss,
    generator_adversarial_loss,
    total_generator_loss,
)
from retrieval.mining import hardest_negatives, mined_order
from retrieval.train_config import PRESETS, DescriptorTrainConfig, descriptor_config
from retrieval.training_data import DescriptorData, monitor_sets, pair_augmentation
from retrieval.validation import SELECT_METRIC, recall_at_1, validate
from toolkit.core.config import to_dict
from toolkit.core.errors import ConfigError
from toolkit.core.runfolder import Overwrite
from toolkit.image.preprocess import PreprocessResult, open_stacks
from toolkit.image.stacks import ImageStack
from toolkit.learn import augment
from toolkit.learn.augment import AugmentParams
from toolkit.learn.inputs import stack_inputs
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

__all__ = [  # the configuration and the data live in their own modules; still importable here
    "PRESETS",
    "SELECT_METRIC",
    "DescriptorData",
    "DescriptorFit",
    "DescriptorTrainConfig",
    "DescriptorTraining",
    "checkpoint_header",
    "descriptor_config",
    "pair_augmentation",
    "recall_at_1",
    "train_descriptor",
]

log = logging.getLogger(__name__)


@contextmanager
def frozen(module: nn.Module) -> Iterator[None]:
    """No gradients into ``module``'s parameters inside the block (``G``'s step through ``D``)."""
    flags = [p.requires_grad for p in module.parameters()]
    for p in module.parameters():
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p, f in zip(module.parameters(), flags):
            p.requires_grad_(f)


def gather_with_grad(x: torch.Tensor, dist: Dist) -> torch.Tensor:
    """All ranks' ``x`` concatenated in rank order (gradients flow back to each rank)."""
    if not dist.active:
        return x
    import warnings

    import torch.distributed.nn.functional as dist_fn

    with warnings.catch_warnings():  # deprecated in favour of a private API; still correct
        warnings.simplefilter("ignore", FutureWarning)
        return torch.cat(dist_fn.all_gather(x))


def make_optimizer(module: nn.Module, config: DescriptorTrainConfig) -> torch.optim.Optimizer:
    """Adam (seed 002) or plain SGD, whose update is linear in the gradient: Adam normalises
    each component, so a parameter with a near-zero gradient (GeM's ``p``) can move by
    ``+-lr`` on float noise alone, and comparing weights would not reveal a gradient scale."""
    if config.optimizer == "sgd":
        return torch.optim.SGD(module.parameters(), lr=config.lr)
    return torch.optim.Adam(module.parameters(), lr=config.lr, betas=config.betas)


class DescriptorTraining:
    """One training run of ``G`` and ``D`` (see :class:`toolkit.learn.training.Trainable`)."""

    #: Step decay does not depend on the total epochs: a finished run resumed with more
    #: epochs ends where a fresh run of those epochs ends.
    schedule_spans_epochs = False

    def __init__(self, config: DescriptorTrainConfig, data: DescriptorData, dist: Dist) -> None:
        self.config, self.data, self.dist = config, data, dist
        self.device = process_device(config.train, dist)
        self.shape = data.stack.shape
        self.xy = np.asarray(data.stack.xy, dtype=np.float64)
        self.g = build_descriptor(config.model, self.shape[0]).to(self.device)
        self.g.input_shape = self.shape
        self.d = build_discriminator(config.model, self.g.tap_channels).to(self.device)
        self.g_net: nn.Module = self.g
        self.d_net: nn.Module = self.d
        if dist.active:
            if self.device.type == "cuda" and config.model.norm == "batch":
                self.g = nn.SyncBatchNorm.convert_sync_batchnorm(self.g)
                self.d = nn.SyncBatchNorm.convert_sync_batchnorm(self.d)
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.g_net = DistributedDataParallel(self.g, device_ids=ids)
            self.d_net = DistributedDataParallel(self.d, device_ids=ids)
        self.opt_g = make_optimizer(self.g, config)
        self.opt_d = make_optimizer(self.d, config)
        every, gamma = config.lr_step_epochs, config.lr_gamma
        self.sched_g = torch.optim.lr_scheduler.StepLR(self.opt_g, every, gamma=gamma)
        self.sched_d = torch.optim.lr_scheduler.StepLR(self.opt_d, every, gamma=gamma)

    def state(self) -> dict[str, Any]:
        return {
            "model": self.g.state_dict(),
            "discriminator": self.d.state_dict(),
            "opt_g": self.opt_g.state_dict(),
            "opt_d": self.opt_d.state_dict(),
            "sched_g": self.sched_g.state_dict(),
            "sched_d": self.sched_d.state_dict(),
        }

    def load_state(self, state: dict[str, Any]) -> None:
        self.g.load_state_dict(state["model"])
        self.d.load_state_dict(state["discriminator"])
        self.opt_g.load_state_dict(state["opt_g"])
        self.opt_d.load_state_dict(state["opt_d"])
        self.sched_g.load_state_dict(state["sched_g"])
        self.sched_d.load_state_dict(state["sched_d"])

    @property
    def share(self) -> int:
        return self.config.train.batch_size // self.dist.world_size

    def images(self, ids: np.ndarray) -> torch.Tensor:
        """float32 ``[B x C x H x W]`` in ``[0, 1]`` of stack images ``ids``, on the device."""
        order = np.argsort(ids, kind="stable")
        rows = np.empty_like(order)
        rows[order] = np.arange(len(ids))
        block = torch.from_numpy(np.asarray(self.data.stack.images[ids[order]]))[rows]
        return block.to(self.device).float().div_(255.0)

    def train_epoch(self, epoch: int, progress: bool) -> dict[str, float]:
        from tqdm.auto import tqdm

        cfg = self.config.train
        if cfg.batch_size % self.dist.world_size:
            raise ConfigError(
                f"global batch {cfg.batch_size} does not split over "
                f"{self.dist.world_size} processes"
            )
        order_gen = epoch_generator(cfg.seed, epoch, stream=0)
        cand_gen = epoch_generator(cfg.seed, epoch, stream=1)
        aug_gen = epoch_generator(cfg.seed, epoch, stream=2)
        pairs = self.data.pairs
        candidates = pairs.draw(cand_gen)
        if self.config.mining.active:
            batches = self.mined_batches(order_gen)
        else:
            batches = list(epoch_batches(len(pairs), cfg.batch_size, order_gen, Dist()))
        self.g_net.train()
        self.d_net.train()
        running = RunningMean()
        bar = tqdm(batches, desc=f"descriptor epoch {epoch + 1}", disable=not progress, leave=False)
        for batch in bar:
            _, h, w = self.shape
            aug = pair_augmentation(self.config, cfg.batch_size, h, w, aug_gen)
            running.update(self.step(pairs.anchors[batch], candidates[batch], aug))
            bar.set_postfix({k: f"{v:.3f}" for k, v in running.means().items()})
        bar.close()
        self.sched_g.step()
        if self.config.loss.adversarial:
            self.sched_d.step()
        return {**running.means(), "lr": float(self.opt_g.param_groups[0]["lr"])}

    def mined_batches(self, generator: torch.Generator) -> list[np.ndarray]:
        """The epoch's global batches, each anchor beside its hardest negatives in a feature
        cache of the current ``G`` (:mod:`retrieval.mining`; one forward pass over the
        anchors, unaugmented). Every rank computes the same cache, so the same batches."""
        anchors, cfg = self.data.pairs.anchors, self.config.mining
        kw = {"batch_size": self.config.embed_batch_size, "device": self.device}
        z = embed_stack(self.g, self.data.stack, anchors, **kw)  # type: ignore[arg-type]
        hard = hardest_negatives(z, self.xy[anchors], cfg.hard_negatives, cfg.negative_radius_m)
        order, b = mined_order(hard, generator), self.config.train.batch_size
        return [order[s : s + b] for s in range(0, len(order) - b + 1, b)]

    def step(
        self, orig: np.ndarray, cand: np.ndarray, aug: tuple[AugmentParams, AugmentParams]
    ) -> dict[str, float]:
        """One alternating D / G update on a *global* batch (this rank takes its share).

        Args:
            orig, cand: int64 ``[B]`` stack indices of the global batch's pairs.
            aug: augmentation parameters of the global batch's originals and candidates.
        """
        n = self.share
        mine = slice(self.dist.rank * n, (self.dist.rank + 1) * n)
        x_orig = augment.apply(self.images(orig[mine]), aug[0][mine])
        x_cand = augment.apply(self.images(cand[mine]), aug[1][mine])
        return self.update(x_orig, x_cand, orig, cand)

    def update(
        self, x_orig: torch.Tensor, x_cand: torch.Tensor, orig: np.ndarray, cand: np.ndarray
    ) -> dict[str, float]:
        """The D and G updates on this rank's (augmented) images.

        Args:
            x_orig, x_cand: float ``[B/W x C x H x W]`` this rank's originals and candidates.
            orig, cand: int64 ``[B]`` the global batch's stack indices (for the positions
                that decide which negatives to exclude).
        """
        n, loss_cfg = self.share, self.config.loss
        z, taps = self.g_net(torch.cat([x_orig, x_cand]))
        z_orig, z_cand = z[:n], z[n:]
        logs: dict[str, float] = {}
        if loss_cfg.adversarial:
            logits = self.d_net([t.detach() for t in taps], return_logits=True)
            d_loss = discriminator_loss(logits[:n], logits[n:])
            self.opt_d.zero_grad(set_to_none=True)
            d_loss.backward()
            self.opt_d.step()
            logs["d"] = float(d_loss.detach())
        parts = {
            "self": self.self_loss(z_orig, z_cand, orig, cand),
            "desc": descriptor_loss(z_orig, z_cand),
        }
        if loss_cfg.adversarial:
            with frozen(self.d):
                logits = self.d(taps, return_logits=True)
            parts["adv"] = generator_adversarial_loss(logits[:n], logits[n:], loss_cfg.adv_form)
        total = total_generator_loss(parts, loss_cfg)
        self.opt_g.zero_grad(set_to_none=True)
        total.backward()
        self.opt_g.step()
        logs.update({k: float(v.detach()) for k, v in parts.items()})
        return {**logs, "total": float(total.detach())}

    def self_loss(
        self, z_orig: torch.Tensor, z_cand: torch.Tensor, orig: np.ndarray, cand: np.ndarray
    ) -> torch.Tensor:
        """``L_self`` of this rank's anchors against the whole global batch's keys.

        Keys are all originals then all candidates (``[2B x D]``); an original's positive is
        its candidate, and with ``symmetric`` a candidate's positive is its original.
        """
        cfg, b, n = self.config.loss, len(orig), self.share
        keys = torch.cat([gather_with_grad(z_orig, self.dist), gather_with_grad(z_cand, self.dist)])
        rows = self.dist.rank * n + torch.arange(n, device=z_orig.device)
        anchors, positive, own = z_orig, rows + b, rows
        if cfg.symmetric:
            anchors = torch.cat([z_orig, z_cand])
            positive, own = torch.cat([rows + b, rows]), torch.cat([rows, rows + b])
        exclude = None
        if cfg.negative_exclusion_m > 0:
            key_xy = np.concatenate([self.xy[orig], self.xy[cand]])
            anchor_xy = key_xy[own.cpu().numpy()]
            gap = np.linalg.norm(anchor_xy[:, None] - key_xy[None], axis=2)
            exclude = torch.from_numpy(gap < cfg.negative_exclusion_m)
        return contrastive_loss(
            anchors,
            keys,
            positive,
            own,
            exclude,
            form=cfg.contrastive,
            temperature=cfg.temperature,
            eps=cfg.eps,
        )

    def validate(self) -> dict[str, float]:
        """:func:`retrieval.validation.validate`: the selection metric (and the monitor)."""
        return validate(self.g, self.data, self.config, self.device)


@dataclass
class DescriptorFit(FitResult):
    """:class:`toolkit.learn.training.FitResult` plus the pair-mining counts."""

    pairs: dict[str, float] = field(default_factory=dict)


def checkpoint_header(
    config: DescriptorTrainConfig, shape: tuple[int, int, int], data: DescriptorData, dist: Dist
) -> dict[str, Any]:
    """Header of every checkpoint: enough for :func:`retrieval.embed.load_descriptor`."""
    comparable, runtime = split_runtime(to_dict(config))
    inputs = {k: v for k, v in stack_inputs(data.stack).items() if k != "places"}
    return {
        "kind": DESCRIPTOR_KIND,
        "config": comparable,
        "runtime": {**runtime, "world_size": dist.world_size},
        "architecture": to_dict(config.model),
        "input_shape": list(shape),
        "inputs": inputs,  # a descriptor answers with images, for any place grid
        "training_data": {"session": data.stack.session, "stack": data.stack.content},
        "stack": str(data.stack.path),
        "session": data.stack.session,
        "pairs": data.pairs.summary(),
    }


def _map_stack(stacks: str | Path | PreprocessResult | ImageStack) -> ImageStack:
    if isinstance(stacks, ImageStack):
        return stacks
    result = stacks if isinstance(stacks, PreprocessResult) else open_stacks(stacks)
    return result.stacks[result.map_session]


def train_descriptor(
    stacks: str | Path | PreprocessResult | ImageStack,
    run_dir: str | Path,
    config: DescriptorTrainConfig | None = None,
    *,
    resume: bool = False,
    overwrite: Overwrite = False,
    progress: bool = True,
    dist: Dist | None = None,
) -> DescriptorFit:
    """Train the descriptor on the map session of ``stacks`` into ``run_dir``.

    Args:
        stacks: a ``mapdiag preprocess`` output folder, its :class:`PreprocessResult`, or the
            map session's :class:`ImageStack` itself (e.g. camera images).
        run_dir: checkpoints (``best``/``last.safetensors``), ``metrics.csv``, ``config.json``.
        config: every knob (default :class:`DescriptorTrainConfig`).
        resume: continue after the last completed epoch in ``run_dir``.
        overwrite: replace a run in ``run_dir`` (without it or ``resume``, a folder holding
            a run is refused; see :func:`toolkit.learn.training.fit`).
        dist: the process group (default: joined from the ``torchrun`` environment).
    Returns:
        The fit result (``best_path`` loads with :func:`retrieval.embed.load_descriptor`).
    """
    config = config or DescriptorTrainConfig()
    if config.train.threads:
        torch.set_num_threads(config.train.threads)
    stack = _map_stack(stacks)
    data = DescriptorData.from_stack(stack, config)
    if config.monitor_every and not isinstance(stacks, ImageStack):
        data.monitor = monitor_sets(
            stacks if isinstance(stacks, PreprocessResult) else open_stacks(stacks),
            data,
            config.monitor_every,
        )
    log.info(
        "descriptor: %s; %d train / %d val / %d test images, database %d, input %s",
        data.pairs.describe(),
        len(data.splits.train),
        len(data.splits.val),
        len(data.splits.test),
        len(data.database),
        stack.shape,
    )
    dist = dist or init_distributed(process_device(config.train))
    set_seed(config.train.seed)
    task = DescriptorTraining(config, data, dist)
    header = checkpoint_header(config, stack.shape, data, dist)
    result = fit(
        task,
        run_dir,
        epochs=config.train.epochs,
        select_metric=SELECT_METRIC,
        select_mode="max",
        header=header,
        dist=dist,
        resume=resume,
        overwrite=overwrite,
        resolved=to_dict(config),
        progress=progress,
        reads=[stack.path],
    )
    return DescriptorFit(**vars(result), pairs=data.pairs.summary())
