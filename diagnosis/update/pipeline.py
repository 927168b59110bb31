"""``mapdiag update``: re-survey only the places the diagnosis flags, and update the map.

``update_map(stacks, out, ...)`` is what the CLI and the notebooks call. Steps: the map's
localizer (built for ``map_session`` from the base model if needed, as the demo does:
:mod:`diagnosis.localizer.maps`) -> the new season's halves -> the diagnosis on the update half ->
the selection within the budget -> the update (classifier fine-tune or database growth) ->
localization on the evaluation half before and after. The run folder holds
``config.json`` (the resolved configuration, written once checked), ``selection.json``,
the updated localizer (``classifier/last.safetensors`` or ``index/``) and ``metrics.json``;
it is a run folder (:func:`toolkit.core.runfolder.open_run`: locked, keyed by the configuration and
the checkpoint's content, committed last), so an interrupted update reads as incomplete and
a folder that holds an update of another configuration is refused unless ``overwrite``.
Its inputs are checked against the seasons they claim (a detection of another season or of
other stacks, a database not of the map session, of another descriptor or of another map
stack: refused by name, :mod:`diagnosis.update.inputs`), and the run records their content
ids (the stacks, the detection, the database, the other maps' classifiers): an input
rewritten at the same path makes the result stale, so the rerun recomputes it.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from diagnosis.change.detect import Detection, localizer_identity
from diagnosis.localizer.maps import classifier_for_session, index_for_session, load_localizer
from diagnosis.localizer.protocol import Localizer
from diagnosis.update.classifier import ClassifierUpdateConfig, ClassifierUpdater
from diagnosis.update.evaluate import localized, metric_name
from diagnosis.update.halves import split_halves
from diagnosis.update.inputs import (
    check_detection,
    check_index,
    detection_identity,
    index_identity,
    stacks_identity,
)
from diagnosis.update.place_evidence import place_evidence
from diagnosis.update.retrieval import IndexUpdateConfig, update_retrieval
from diagnosis.update.selection import SelectConfig, select_images
from retrieval.localizer import RetrievalLocalizer
from toolkit.core.config import param, to_dict
from toolkit.core.errors import ConfigError
from toolkit.core.io import read_json, write_json
from toolkit.core.runfolder import file_digest, open_run
from toolkit.image.preprocess import PreprocessResult, open_stacks

log = logging.getLogger(__name__)

#: The run-folder kind of an update (:func:`toolkit.core.runfolder.open_run`).
UPDATE_KIND = "map update"


@dataclass(frozen=True)
class UpdateConfig:
    selection: SelectConfig = field(default_factory=SelectConfig)
    eval_traversals: int = param(1, "last traversals of the new season: the evaluation half")
    classifier: ClassifierUpdateConfig = field(default_factory=ClassifierUpdateConfig)
    database: IndexUpdateConfig = field(default_factory=IndexUpdateConfig)


@dataclass
class UpdateResult:
    out: Path
    metrics: dict[str, Any]
    localizer_path: Path

    def render(self) -> str:
        m = self.metrics
        return (
            f"{m['select']} at {100 * m['budget']:.0f}%: {m['images']} of {m['update_images']} "
            f"update-half images of {m['new_session']} in {m['places']} places; "
            f"{m['localizer']} {m['metric']} on the evaluation half ({m['eval_images']} images) "
            f"{m['before']:.3f} -> {m['after']:.3f} ({m['after'] - m['before']:+.3f}) -> "
            f"{self.localizer_path}"
        )


def map_localizer(
    stacks: PreprocessResult,
    kind: Literal["classifier", "retrieval"],
    checkpoint: str | Path,
    map_session: str,
    work: Path,
    *,
    index: str | Path | None = None,
    device: str = "auto",
    progress: bool = False,
) -> tuple[Localizer, Path]:
    """The map session's localizer and its checkpoint (classifier) or index folder."""
    if kind == "classifier":
        path = classifier_for_session(
            stacks, checkpoint, map_session, work / "map-classifier", progress=progress
        )
        return load_localizer("classifier", path, device=device)[0], Path(path)
    folder = (
        Path(index)
        if index
        else index_for_session(
            stacks, checkpoint, map_session, work / "map-index", device=device, progress=progress
        )
    )
    loc, _ = load_localizer(
        "retrieval", checkpoint, index=folder, places_csv=stacks.out / "places.csv", device=device
    )
    return loc, folder


def update_map(
    stacks: str | Path | PreprocessResult,
    out: str | Path,
    *,
    localizer: Literal["classifier", "retrieval"],
    checkpoint: str | Path,
    map_session: str,
    new_session: str,
    config: UpdateConfig | None = None,
    index: str | Path | None = None,
    others: Mapping[str, Localizer] | None = None,
    detection: Detection | str | Path | None = None,
    overwrite: bool = False,
    device: str = "auto",
    progress: bool = False,
) -> UpdateResult:
    """Select, update and evaluate (module docstring).

    Args:
        localizer: which localizer to update; ``checkpoint`` its classifier or descriptor.
        map_session: the map to update; new_session: the new season (driven twice or more).
        index: retrieval: the map's database (default: built for ``map_session``); refused
            unless it is of ``map_session``'s stack, made with ``checkpoint``.
        others, detection: extra evidence for the diagnosis (:func:`place_evidence`);
            ``detection`` a ``mapdiag detect`` folder (or one in memory) of ``new_session``'s
            stack against ``map_session``: another one is refused.
    """
    config = config or UpdateConfig()
    stacks = stacks if isinstance(stacks, PreprocessResult) else open_stacks(stacks)
    for name in (map_session, new_session):
        if name not in stacks.stacks:
            raise ConfigError(f"{stacks.out}: no session {name!r} (has {list(stacks.stacks)})")
    if map_session == new_session:
        raise ConfigError("--map and --new name the same session")
    split_halves(stacks.stacks[new_session], config.eval_traversals)  # refuses one traversal
    out = Path(out)
    checkpoint_sha256 = file_digest(checkpoint)
    detection_dir = None
    if detection is not None and not isinstance(detection, Detection):
        detection_dir = Path(detection)
        detection = Detection.load(detection_dir)
    if detection is not None:
        check_detection(detection, stacks, map_session, new_session, detection_dir)
    database = Path(index) if index and localizer == "retrieval" else None
    if database is not None:
        check_index(database, stacks, map_session, new_session, checkpoint_sha256, checkpoint)
    resolved = {
        "config": to_dict(config),
        "localizer": localizer,
        "checkpoint": str(Path(checkpoint).resolve()),
        "checkpoint_sha256": checkpoint_sha256,
        "index": str(Path(index).resolve()) if index else None,
        "map_session": map_session,
        "new_session": new_session,
        "stacks": str(stacks.out.resolve()),
        "others": sorted(others or {}),
        "detection": (
            str(detection_dir.resolve())
            if detection_dir is not None
            else ("in memory" if detection is not None else None)
        ),
    }
    # What the inputs hold: rewritten at the same paths, they make the result stale.
    inputs = {
        "stacks": stacks_identity(stacks),
        "detection": (
            detection_identity(detection, detection_dir) if detection is not None else None
        ),
        "index": index_identity(database) if database is not None else None,
        "others": {name: localizer_identity(loc) for name, loc in sorted((others or {}).items())},
    }
    reads = [stacks.out, Path(checkpoint)]
    reads += [p for p in (detection_dir, database) if p is not None]
    target = out / ("classifier/last.safetensors" if localizer == "classifier" else "index")
    with open_run(
        out, UPDATE_KIND, resolved, inputs=inputs, overwrite=overwrite, reads=reads
    ) as run:
        if run.done:
            return UpdateResult(out, dict(read_json(out / "metrics.json")), target)
        run.begin()
        write_json(out / "config.json", resolved)
        metrics = _update(stacks, localizer, checkpoint, map_session, new_session, config,
                          database, others, detection, out, target, device, progress)  # fmt: skip
        run.commit(files=["config.json", "selection.json", "metrics.json"])
    return UpdateResult(out, metrics, target)


def _update(
    stacks: PreprocessResult,
    localizer: Literal["classifier", "retrieval"],
    checkpoint: str | Path,
    map_session: str,
    new_session: str,
    config: UpdateConfig,
    index: str | Path | None,
    others: Mapping[str, Localizer] | None,
    detection: Detection | None,
    out: Path,
    target: Path,
    device: str,
    progress: bool,
) -> dict[str, Any]:
    """The steps of :func:`update_map` inside its run folder; returns the metrics written."""

    stack = stacks.stacks[new_session]
    halves = split_halves(stack, config.eval_traversals)
    loc, source = map_localizer(
        stacks, localizer, checkpoint, map_session, out, index=index, device=device,
        progress=progress,
    )  # fmt: skip
    sel_cfg = config.selection
    evidence = (
        place_evidence(
            loc, stack, halves.update, sel_cfg.evidence, others=others, detection=detection
        )
        if sel_cfg.select == "diagnosis"
        else None
    )
    selection = select_images(halves, sel_cfg, stack.places, evidence)
    write_json(
        out / "selection.json",
        {**selection.to_dict(), "evidence": evidence.to_dict() if evidence else None},
    )
    radius = sel_cfg.evidence.radius_m
    before = localized(loc, stack, halves.evaluate, radius)
    if isinstance(loc, RetrievalLocalizer):
        # the map stack the database was made from, for a later update of this one
        made_from = {"map_stack": stacks.stacks[map_session].content}
        updated: Localizer = update_retrieval(
            loc, stack, selection.indices, target, config.database, record=made_from
        )
    else:
        fit = ClassifierUpdater(stacks, source, config.classifier).update(
            new_session, selection.indices, out / "classifier", progress=progress
        )
        updated = load_localizer("classifier", fit.last_path, device=device)[0]
    after = localized(updated, stack, halves.evaluate, radius)
    metrics = {
        "select": selection.method,
        "budget": selection.budget,
        "images": len(selection.indices),
        "places": len(selection.places),
        "update_images": len(halves.update),
        "eval_images": len(halves.evaluate),
        "map_session": map_session,
        "new_session": new_session,
        "localizer": localizer,
        "metric": metric_name(loc, radius),
        "before": float(before.mean()),
        "after": float(after.mean()),
    }
    write_json(out / "metrics.json", metrics)
    return metrics
