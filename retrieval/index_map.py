"""The ``mapdiag index`` step: a trained descriptor's database over the map session.

``index_map(stacks, checkpoint, out)`` is the one library function behind the command and the
notebooks; :func:`build_map_index` is the same with any ``embed`` (a stub in tests, the raw
BEV baseline). Steps: the descriptor's own split of the map stack -> the database sampled
along each traversal -> embed + index -> the temperature calibrated on the validation images
(see :mod:`retrieval.localizer`) -> the index folder, whose header records all of it,
including what its query images must match (:mod:`toolkit.learn.inputs`). The folder is a run
folder keyed by the descriptor's content, the map stack's content, the place list and every
setting: an index of the same key is reused, another one is refused unless ``overwrite``.
"""

from __future__ import annotations

import logging
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from retrieval.index import INDEX_KIND, DescriptorIndex, IndexConfig, build_index
from retrieval.localizer import (
    Embed,
    RetrievalLocalizer,
    calibrate_temperature,
    mean_entropy,
    pdv_from_neighbours,
)
from toolkit.core.config import check_fields, param, replace, to_dict
from toolkit.core.errors import ConfigError, DatasetError
from toolkit.core.runfolder import Overwrite, file_digest, open_run
from toolkit.image.places import PlaceTable
from toolkit.image.stacks import ImageStack, float_batches
from toolkit.learn.inputs import places_record, stack_inputs
from toolkit.learn.splits import SplitConfig, map_splits

log = logging.getLogger(__name__)


def embed_stack_images(
    embed: Embed,
    stack: ImageStack,
    indices: np.ndarray,
    *,
    batch_size: int = 64,
    progress: bool = False,
) -> np.ndarray:
    """float32 ``[N, dim]`` descriptors of ``stack`` images ``indices`` with any ``embed``."""
    from tqdm.auto import tqdm

    out = []
    batches = float_batches(stack, indices, batch_size)
    total = -(-len(indices) // batch_size)
    with torch.no_grad():
        for _, images in tqdm(batches, desc="embed", total=total, disable=not progress):
            out.append(embed(torch.from_numpy(images)).detach().float().cpu().numpy())
    if not out:
        raise DatasetError(f"{stack.path}: no images to embed")
    return np.concatenate(out)


@dataclass(frozen=True)
class MapIndex:
    """What :func:`build_map_index` made: the index, where it went, and its calibration."""

    index: DescriptorIndex
    out: Path
    temperature: float
    val_queries: int
    val_mean_entropy_nat: float


def build_map_index(
    map_stack: ImageStack,
    embed: Embed,
    place_table: PlaceTable,
    out: str | Path,
    config: IndexConfig | None = None,
    *,
    spacing_m: float = 0.0,
    split: SplitConfig | None = None,
    k: int = 25,
    margin: float = 1.0,
    target_entropy_nat: float = 0.3,
    batch_size: int = 64,
    header: dict[str, Any] | None = None,
    overwrite: Overwrite = False,
    progress: bool = True,
) -> MapIndex:
    """Embed the map session's training images, index them, calibrate tau, save to ``out``.

    Steps: the descriptor's own train/val/test split of the map stack (``split``: pass the
    checkpoint's, so validation images never enter the database) -> the database sampled
    every ``spacing_m`` of path per traversal -> embed + index -> tau calibrated on the
    validation images (unmasked) -> ``out`` written with k, margin, tau and ``header``.
    ``header["descriptor"]["sha256"]`` identifies ``embed``; without it (a stub, an
    in-memory model) ``out`` is never taken as up to date.
    """
    # Every training image goes into the database, even when training thinned them.
    split = replace(split or SplitConfig(), train_every=1)
    descriptor = (header or {}).get("descriptor", {}).get("sha256")
    key = {
        "descriptor": descriptor or {"in_memory": secrets.token_hex(8)},
        "stack": map_stack.content,
        "places": places_record(place_table),
        "config": to_dict(config or IndexConfig()),
        "spacing_m": spacing_m,
        "split": to_dict(split),
        "k": k,
        "margin": margin,
        "target_entropy_nat": target_entropy_nat,
    }
    with open_run(out, INDEX_KIND, key, overwrite=overwrite, reads=[map_stack.path]) as run:
        if run.done:
            log.info("%s: up to date, skipped", out)
            return _reopen(Path(out))
        run.begin()
        made = _build(
            map_stack, embed, place_table, Path(out), config, spacing_m, split, k, margin,
            target_entropy_nat, batch_size, header, progress,
        )  # fmt: skip
        run.commit()
    return made


def _reopen(out: Path) -> MapIndex:
    index = DescriptorIndex.load(out)
    calibration = index.header["calibration"]
    return MapIndex(
        index,
        out,
        float(index.header["temperature"]),
        int(calibration["val_queries"]),
        float(calibration["mean_entropy_nat"]),
    )


def _build(
    map_stack: ImageStack,
    embed: Embed,
    place_table: PlaceTable,
    out: Path,
    config: IndexConfig | None,
    spacing_m: float,
    split: SplitConfig,
    k: int,
    margin: float,
    target_entropy_nat: float,
    batch_size: int,
    header: dict[str, Any] | None,
    progress: bool,
) -> MapIndex:
    from retrieval.pairs import database_indices

    splits = map_splits(map_stack.traversals, np.ones(len(map_stack), dtype=bool), split)
    train = splits.train
    db = train[database_indices(map_stack.xy[train], spacing_m, map_stack.traversals[train])]
    z = embed_stack_images(embed, map_stack, db, batch_size=batch_size, progress=progress)
    index = build_index(
        z,
        map_stack.poses[db],
        map_stack.places[db],
        config,
        session=map_stack.session,
        image_index=db,
        stamps=map_stack.stamps[db],
        traversals=map_stack.traversals[db],
    )
    localizer = RetrievalLocalizer(
        embed, index, place_table, map_stack.shape, k=k, margin=margin, batch_size=batch_size
    )
    d, columns = stack_neighbours(localizer, map_stack, splits.val)
    tau = calibrate_temperature(
        d, columns, len(place_table), target_entropy_nat=target_entropy_nat, margin=margin
    )
    entropy = mean_entropy(pdv_from_neighbours(d, columns, len(place_table), tau, margin))
    index.header.update(
        {
            **(header or {}),
            "input_shape": list(map_stack.shape),
            "inputs": stack_inputs(map_stack, place_table),
            "stack": str(map_stack.path),
            "spacing_m": spacing_m,
            "split": to_dict(split),
            "k": k,
            "margin": margin,
            "temperature": tau,
            "calibration": {
                "target_entropy_nat": target_entropy_nat,
                "val_queries": len(splits.val),
                "mean_entropy_nat": entropy,
            },
        }
    )
    index.write(out)
    log.info("%s: %r, tau %.4g (val mean entropy %.3f nat)", out, index, tau, entropy)
    return MapIndex(index, Path(out), tau, len(splits.val), entropy)


def stack_neighbours(
    localizer: RetrievalLocalizer, stack: ImageStack, indices: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Top-``K`` neighbours of stack images ``indices``, read one batch at a time.

    Returns:
        ``(distances [N, K], place columns [N, K])`` (column -1: no neighbour / no place).
    """
    d_all, c_all = [], []
    for _, images in float_batches(stack, indices, localizer.batch_size):
        d, idx = localizer.neighbours(torch.from_numpy(images))
        d_all.append(d)
        c_all.append(localizer.columns(idx))
    if not d_all:
        raise DatasetError(f"{stack.path}: no query images")
    return np.concatenate(d_all), np.concatenate(c_all)


@dataclass(frozen=True)
class MapIndexConfig:
    """The ``mapdiag index`` step besides the faiss index itself (:class:`IndexConfig`): which
    map images go in, and how the retrieval localizer turns neighbours into a PDV."""

    spacing_m: float | None = param(
        None,
        "database: one training image every S m of path per traversal (default: the spacing "
        "the descriptor was validated with) [m]",
        ">= 0",
    )
    k: int = param(25, "neighbours per query of the localizer", ">= 1")
    margin: float = param(1.0, "places without a neighbour: d_K + margin * tau", ">= 0")
    target_entropy: float = param(
        0.3, "tau calibration: mean PDV entropy of unmasked validation images [nat]", "> 0"
    )
    batch_size: int = param(64, "images per forward pass", ">= 1")

    def __post_init__(self) -> None:
        check_fields(self)
        if self.k < 1 or self.batch_size < 1:
            raise ConfigError(f"index: k={self.k} and batch_size={self.batch_size} must be >= 1")
        if not self.target_entropy > 0 or not self.margin >= 0:
            raise ConfigError(
                f"index: target_entropy={self.target_entropy} must be > 0 and "
                f"margin={self.margin} >= 0"
            )
        if self.spacing_m is not None and not self.spacing_m >= 0:
            raise ConfigError(f"index: spacing_m={self.spacing_m} must be >= 0")


def index_map(
    stacks: str | Path,
    checkpoint: str | Path,
    out: str | Path,
    config: IndexConfig | None = None,
    step: MapIndexConfig | None = None,
    *,
    device: str = "auto",
    overwrite: Overwrite = False,
    progress: bool = True,
) -> MapIndex:
    """``mapdiag index``: the database of a trained descriptor over a preprocessed map session.

    The split and the database spacing default to the ones the descriptor was trained and
    validated with (read from the checkpoint header), so its validation and test images stay
    out of the database. Map images other than the descriptor's inputs (another resolution,
    image size, height band) are refused by name; so is an ``out`` holding another index,
    unless ``overwrite``.
    """
    from retrieval.embed import as_device, load_descriptor
    from toolkit.core.config import from_dict
    from toolkit.image.preprocess import open_stacks
    from toolkit.learn.checkpoint import read_header
    from toolkit.learn.inputs import check_inputs, header_inputs

    step = step or MapIndexConfig()
    spacing_m = step.spacing_m
    result = open_stacks(stacks)
    head = read_header(checkpoint)
    map_stack = result.stacks[result.map_session]
    check_inputs(header_inputs(head), stack_inputs(map_stack), checkpoint, map_stack.path)
    trained = head.get("config", {})
    split = from_dict(SplitConfig, trained["split"]) if "split" in trained else SplitConfig()
    spacing = float(trained.get("database_spacing_m", 0.0)) if spacing_m is None else spacing_m
    dev = as_device(device)
    model = load_descriptor(checkpoint, dev)

    def embed(x: torch.Tensor) -> torch.Tensor:
        return model.embed(x.to(dev, torch.float32))

    return build_map_index(
        map_stack,
        embed,
        result.places,
        out,
        config,
        spacing_m=spacing,
        split=split,
        k=step.k,
        margin=step.margin,
        target_entropy_nat=step.target_entropy,
        batch_size=step.batch_size,
        header={
            "descriptor": descriptor_record(checkpoint, head),
            "places_csv": str((result.out / "places.csv").resolve()),
        },
        overwrite=overwrite,
        progress=progress,
    )


def descriptor_record(checkpoint: str | Path, head: dict[str, Any]) -> dict[str, Any]:
    """What an index records of its descriptor (the digest identifies it)."""
    return {
        "checkpoint": str(Path(checkpoint).resolve()),
        "sha256": file_digest(checkpoint),
        "architecture": head.get("architecture"),
        "input_shape": head.get("input_shape"),
    }
