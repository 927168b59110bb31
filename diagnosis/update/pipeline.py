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

The step itself is one orchestration, shared with the maintenance experiment
(:mod:`diagnosis.update.experiment`, which runs it once per arm): :func:`diagnose` (halves ->
place evidence), then :func:`update_step` (select -> localize before -> update -> localize
after) with the localizer's update from :func:`update_run`.
"""

from __future__ import annotations

import logging
import shutil
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from diagnosis.change.detect import Detection, localizer_identity
from diagnosis.localizer.maps import classifier_for_session, index_for_session, load_localizer
from diagnosis.localizer.protocol import Localizer
from diagnosis.update.classifier import ClassifierUpdateConfig, ClassifierUpdater
from diagnosis.update.evaluate import localized, metric_name, retrieval_hits
from diagnosis.update.halves import Halves, split_halves
from diagnosis.update.inputs import (
    check_detection,
    check_index,
    detection_identity,
    index_identity,
    stacks_identity,
)
from diagnosis.update.place_evidence import EvidenceConfig, PlaceEvidence, place_evidence
from diagnosis.update.retrieval import IndexUpdateConfig, update_retrieval
from diagnosis.update.selection import SelectConfig, Selection, select_images
from retrieval.index_map import embed_stack_images
from retrieval.localizer import RetrievalLocalizer
from toolkit.core.config import param, to_dict
from toolkit.core.errors import ConfigError
from toolkit.core.io import read_json, write_json
from toolkit.core.runfolder import file_digest, open_run
from toolkit.image.preprocess import PreprocessResult, open_stacks
from toolkit.image.stacks import ImageStack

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
            f"{m['select']} at {100 * m['survey_fraction']:.0f}%: {m['images']} of {m['update_images']} "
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

    loc, source = map_localizer(
        stacks, localizer, checkpoint, map_session, out, index=index, device=device,
        progress=progress,
    )  # fmt: skip
    sel_cfg = config.selection
    diagnosis = diagnose(
        loc, stacks.stacks[new_session], config.eval_traversals, sel_cfg.evidence,
        others=others, detection=detection, needed=sel_cfg.select == "diagnosis",
    )  # fmt: skip
    halves, evidence = diagnosis.halves, diagnosis.evidence
    radius = sel_cfg.evidence.radius_m
    run = update_run(
        stacks, loc, new_session, halves, source, config.classifier, config.database, radius,
        where=lambda _: target if isinstance(loc, RetrievalLocalizer) else out / "classifier",
        keep=True,
        # the map stack the database was made from, for a later update of this one
        record={"map_stack": stacks.stacks[map_session].content},
        device=device,
        progress=progress,
    )  # fmt: skip
    step = update_step(diagnosis, sel_cfg, run)
    selection = step.selection
    write_json(
        out / "selection.json",
        {**selection.to_dict(), "evidence": evidence.to_dict() if evidence else None},
    )
    metrics = {
        "select": selection.method,
        "survey_fraction": selection.survey_fraction,
        "images": len(selection.indices),
        "places": len(selection.places),
        "update_images": len(halves.update),
        "eval_images": len(halves.evaluate),
        "map_session": map_session,
        "new_session": new_session,
        "localizer": localizer,
        "metric": metric_name(loc, radius),
        "before": float(step.before.mean()),
        "after": float(step.after.mean()),
    }
    write_json(out / "metrics.json", metrics)
    return metrics


# ---------------------------------------------------------------- the step, for one or many updates
#: ``(selection or None, name) -> bool [E]``: localization on the evaluation half after an
#: update with ``selection`` (None: the map as it is); ``name`` names the update (its folder).
UpdateRun = Callable[[Selection | None, str], np.ndarray]


@dataclass(frozen=True)
class Diagnosis:
    """The new season's halves and the diagnosis of its update half (None when not needed)."""

    stack: ImageStack
    halves: Halves
    evidence: PlaceEvidence | None


@dataclass(frozen=True)
class UpdateStep:
    """One update: the images it took and the evaluation half's hits (bool ``[E]``) before
    and after it."""

    selection: Selection
    before: np.ndarray
    after: np.ndarray


def diagnose(
    localizer: Localizer,
    stack: ImageStack,
    eval_traversals: int,
    config: EvidenceConfig,
    *,
    others: Mapping[str, Localizer] | None = None,
    detection: Detection | None = None,
    needed: bool = True,
) -> Diagnosis:
    """The first steps of an update: the new season's halves, then the place evidence on the
    update half (``needed``: only selection by diagnosis reads it)."""
    halves = split_halves(stack, eval_traversals)
    evidence = (
        place_evidence(localizer, stack, halves.update, config, others=others, detection=detection)
        if needed
        else None
    )
    return Diagnosis(stack, halves, evidence)


def update_step(
    diagnosis: Diagnosis,
    config: SelectConfig,
    run: UpdateRun,
    *,
    name: str = "",
    before: np.ndarray | None = None,
) -> UpdateStep:
    """Select -> localize before -> update -> localize after: what ``mapdiag update`` runs
    once (:func:`update_map`) and the maintenance experiment once per arm
    (:func:`diagnosis.update.experiment.maintenance_experiment`).

    Args:
        run: the localizer's update and measurement (:func:`update_run`).
        name: the update's name (its folder, for ``run``).
        before: the hits without an update when already measured (the experiment's ``none``
            arm); measured by ``run`` otherwise.
    """
    selection = select_images(diagnosis.halves, config, diagnosis.stack.places, diagnosis.evidence)
    before = run(None, "none") if before is None else before
    return UpdateStep(selection, before, run(selection, name))


def update_run(
    stacks: PreprocessResult,
    localizer: Localizer,
    new_session: str,
    halves: Halves,
    checkpoint: str | Path | None,
    classifier: ClassifierUpdateConfig,
    database: IndexUpdateConfig,
    radius: float,
    *,
    where: Callable[[str], Path],
    keep: bool,
    record: Mapping[str, Any] | None = None,
    device: str = "auto",
    progress: bool = False,
) -> UpdateRun:
    """How ``localizer`` is updated and measured, for :func:`update_step`.

    Args:
        checkpoint: the map classifier's (retrieval: unused).
        where: an update's name -> its folder (the classifier's fine-tuning run; the
            retrieval database, when kept).
        keep: ``mapdiag update``: each update is kept at ``where(name)`` (a database with
            ``record`` in its header) and measured as loaded (on ``device``). Otherwise (the
            experiment, many updates of one map): the update-half and evaluation images are
            embedded once (retrieval) or the body features cached once (a head-only
            classifier update), each update is measured from them and not kept.
    """
    stack = stacks.stacks[new_session]
    if isinstance(localizer, RetrievalLocalizer):
        return _retrieval_run(localizer, stack, halves, database, radius, where, keep, record)
    if checkpoint is None:
        raise ValueError("the classifier experiment needs the map classifier's checkpoint")
    updater = ClassifierUpdater(stacks, checkpoint, classifier)

    def run_classifier(selection: Selection | None, name: str) -> np.ndarray:
        if selection is None:
            return localized(localizer, stack, halves.evaluate, radius)
        folder = where(name)
        fit = updater.update(new_session, selection.indices, folder, progress=progress)
        if keep:
            updated = load_localizer("classifier", fit.last_path, device=device)[0]
            return localized(updated, stack, halves.evaluate, radius)
        hits = updater.localized(fit.last_path, new_session, halves.evaluate)
        shutil.rmtree(folder, ignore_errors=True)
        return hits

    return run_classifier


def _retrieval_run(
    localizer: RetrievalLocalizer,
    stack: ImageStack,
    halves: Halves,
    config: IndexUpdateConfig,
    radius: float,
    where: Callable[[str], Path],
    keep: bool,
    record: Mapping[str, Any] | None,
) -> UpdateRun:
    vectors = z = None
    if keep:

        def hits(loc: RetrievalLocalizer) -> np.ndarray:
            return localized(loc, stack, halves.evaluate, radius)

    else:
        vectors = localizer.index.vectors()
        z = np.zeros((len(stack), localizer.index.dim), np.float32)
        z[halves.update] = embed_stack_images(localizer.embed, stack, halves.update)
        z_eval = embed_stack_images(localizer.embed, stack, halves.evaluate)
        xy_eval = stack.xy[halves.evaluate]

        def hits(loc: RetrievalLocalizer) -> np.ndarray:
            return retrieval_hits(loc.index, z_eval, xy_eval, radius)

    def run_retrieval(selection: Selection | None, name: str) -> np.ndarray:
        if selection is None:
            return hits(localizer)
        updated = update_retrieval(
            localizer, stack, selection.indices, where(name) if keep else None, config,
            vectors=vectors, descriptors=z, record=record,
        )  # fmt: skip
        return hits(updated)

    return run_retrieval
