"""One localizer per map session: what "the map" is for each season pair.

Seeds 000/001 pair seasons as (map, live): WI->SP, SP->SU, SU->AU, each diagnosed by a
localizer of its map season. The base models are trained on the stacks' map session (the one
driven several times). For another map session:

* the retrieval localizer keeps its descriptor and gets that session's images as its
  database (for retrieval, the database *is* the map);
* the classifier is fine-tuned from the base model on that session's images (seed 000's
  domain adaptation: retrain on the new experience), a few epochs with the same mask
  augmentation, over the same place list.

``load_localizer`` rebuilds either kind from files, for the CLI and the notebooks.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
import torch

from diagnosis.localizer.classifier import ClassifierConfig, ClassifierLocalizer
from diagnosis.localizer.protocol import Localizer
from diagnosis.localizer.train_classifier import train_classifier
from retrieval.index_map import build_map_index, descriptor_record
from retrieval.localizer import RetrievalLocalizer
from toolkit.core.config import from_dict, replace
from toolkit.core.errors import ConfigError
from toolkit.image.preprocess import PreprocessResult
from toolkit.learn.checkpoint import read_header
from toolkit.learn.inputs import check_inputs, header_inputs, stack_inputs
from toolkit.learn.splits import SplitConfig

LocalizerKind = Literal["classifier", "retrieval"]


def single_traversal_split(split: SplitConfig, traversals: np.ndarray) -> SplitConfig:
    """Hold out no test traversal when a session was driven once (validation still is)."""
    if len(np.unique(traversals)) <= split.test_traversals:
        return replace(split, test_traversals=0)
    return split


def classifier_for_session(
    stacks: PreprocessResult,
    base: str | Path,
    session: str,
    run_dir: str | Path,
    *,
    epochs: int = 4,
    resume: bool = True,
    progress: bool = True,
) -> Path:
    """The classifier of map ``session``: the base model, or fine-tuned from it (a fine-tune
    of another base or setting in ``run_dir`` is replaced; images other than the base's
    inputs are refused by name)."""
    head = read_header(base)
    stack = stacks.stacks[session]
    check_inputs(header_inputs(head), stack_inputs(stack, stacks.places), base, stack.path)
    if session == head.get("map_session"):
        return Path(base)
    config = from_dict(ClassifierConfig, head["config"])
    split = single_traversal_split(config.split, stacks.stacks[session].traversals)
    tuned = replace(
        config,
        weights=str(base),
        split=split,
        train=replace(config.train, epochs=epochs),
    )
    result = train_classifier(
        stacks, run_dir, tuned, session=session, resume=resume, overwrite="stale",
        progress=progress,
    )  # fmt: skip
    return result.best_path


def index_for_session(
    stacks: PreprocessResult,
    descriptor: str | Path,
    session: str,
    out: str | Path,
    *,
    device: str = "auto",
    progress: bool = True,
) -> Path:
    """The retrieval database of map ``session`` (its training images, spaced as trained);
    an index of the same descriptor and stack in ``out`` is reused, another one replaced."""
    from retrieval.embed import as_device, load_descriptor

    out = Path(out)
    head = read_header(descriptor)
    trained = head.get("config", {})
    split = from_dict(SplitConfig, trained["split"]) if "split" in trained else SplitConfig()
    stack = stacks.stacks[session]
    check_inputs(header_inputs(head), stack_inputs(stack), descriptor, stack.path)
    split = single_traversal_split(split, stack.traversals)
    dev = as_device(device)
    model = load_descriptor(descriptor, dev)

    def embed(x: torch.Tensor) -> torch.Tensor:
        return model.embed(x.to(dev, torch.float32))

    build_map_index(
        stack,
        embed,
        stacks.places,
        out,
        spacing_m=float(trained.get("database_spacing_m", 0.0)),
        split=split,
        header={"descriptor": descriptor_record(descriptor, head)},
        overwrite="stale",
        progress=progress,
    )
    return out


def load_localizer(
    kind: LocalizerKind,
    checkpoint: str | Path,
    *,
    index: str | Path | None = None,
    places_csv: str | Path | None = None,
    device: str = "auto",
) -> tuple[Localizer, str]:
    """``(localizer, its map session)`` from files."""
    if kind == "classifier":
        loc = ClassifierLocalizer.load(checkpoint, device)
        return loc, str(read_header(checkpoint).get("map_session", ""))
    if index is None or places_csv is None:
        raise ConfigError("the retrieval localizer needs --index and the stacks' places.csv")
    retrieval = RetrievalLocalizer.from_files(checkpoint, index, places_csv, device)
    names = retrieval.index.session_names
    return retrieval, str(names[0]) if names else ""
