"""``mapdiag demo``: the whole pipeline on the synthetic world, from nothing to a report.

The steps (each skips when its outputs are up to date, so a rerun resumes)::

    simulate -> preprocess -> train classifier -> train descriptor -> index the map
    -> evaluate localization -> per season pair: map localizers, WFM with both localizers,
       exact + registration truth, scores, MS / TH sweeps, relevance-feedback strategies
    -> classifier vs retrieval -> multi-map mutual diagnosis -> report.html + metrics.json

``run_demo(out, config)`` is what the CLI and the notebooks call; the settings and their
presets are in :mod:`diagnosis.demo_settings`, whose ``DEMO_PRESETS`` hold the full (small world)
and ``quick`` (tiny world) settings. The steps themselves are in
:mod:`diagnosis.demo_steps`, what they measure (``metrics.json``) in :mod:`diagnosis.demo_results`,
the report in :mod:`diagnosis.report.demo_report`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, TypeVar

import torch

from diagnosis import demo_steps as steps
from diagnosis.change.compare import comparison_table
from diagnosis.demo_results import DemoMetrics, PairStudy, PairSweeps, Record
from diagnosis.demo_settings import DemoConfig, demo_config
from diagnosis.demo_steps import demo_world, multimap_record
from diagnosis.evidence.learn_change import preset_config, train_change_net
from diagnosis.localizer.classifier import ClassifierConfig
from diagnosis.localizer.train_classifier import train_classifier
from diagnosis.score.experiments import PairResult, diagnose_pair, pair_name, preset_scores
from diagnosis.score.peers import pair_peers
from retrieval.train import DescriptorTrainConfig, descriptor_config, train_descriptor
from toolkit.core.config import key_dict, replace, to_dict
from toolkit.core.errors import ConfigError
from toolkit.core.io import write_json
from toolkit.core.runfolder import fingerprint, open_run, watch_begun
from toolkit.image.preprocess import PreprocessResult, preprocess
from toolkit.learn.training import TrainConfig
from toolkit.score.metrics import agreement

log = logging.getLogger(__name__)
T = TypeVar("T")

# DemoConfig and demo_config live in diagnosis.demo_settings; users import them from here too
__all__ = ["DemoConfig", "DemoResult", "demo_config", "demo_key", "run_demo"]


@dataclass(frozen=True)
class StageRun:
    """One run of a stage: its wall time and the run folders it began, in order
    (:func:`toolkit.core.runfolder.watch_begun`)."""

    name: str
    seconds: float
    begun: tuple[Path, ...] = ()

    @property
    def up_to_date(self) -> bool:
        """It began no run folder: every result kept in one was up to date and read back. (A
        stage that keeps no run folder, the realism table or the report, begins none either:
        it recomputes every time.)"""
        return not self.begun


@dataclass
class DemoResult:
    out: Path
    metrics: DemoMetrics
    report: Path
    seconds: dict[str, float]
    #: Every stage run, in order (a per-pair stage once per pair).
    stages: list[StageRun] = field(default_factory=list)


class Stages:
    """Runs named steps, logs and times them (the report shows the timings) and records, per
    run, the run folders the step began: none when its results were up to date."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.runs: list[StageRun] = []

    def run(self, name: str, step: Callable[[], T]) -> T:
        log.info("demo: %s", name)
        t0 = time.perf_counter()
        with watch_begun() as begun:
            value = step()
        seconds = time.perf_counter() - t0
        self.seconds[name] = self.seconds.get(name, 0.0) + seconds
        self.runs.append(StageRun(name, seconds, tuple(begun)))
        return value


def _pairs(config: DemoConfig, sessions: list[str]) -> list[tuple[str, str]]:
    """The (map, live) season pairs of ``config.pairs``; a pair naming a session the stacks
    do not hold, or one session twice (nothing changed), is refused, never dropped."""
    out = []
    for spec in config.pairs:
        a, _, b = spec.partition(":")
        unknown = [name for name in (a, b) if name not in sessions]
        if unknown:
            raise ConfigError(
                f"--pairs {spec}: no session {unknown[0]!r} in the data; its sessions are "
                f"{', '.join(sessions)}"
            )
        if a == b:
            raise ConfigError(f"--pairs {spec}: the map and live seasons are one session")
        out.append((a, b))
    return out


def detailed_pairs(pairs: list[T], n: int) -> list[T]:
    """The pairs the studies beside the diagnosis run on: the first ``n`` (0: every one)."""
    return pairs[:n] if n else list(pairs)


DEMO_KIND = "demo"


def run_demo(
    out: str | Path,
    config: DemoConfig | None = None,
    progress: bool = True,
    overwrite: bool = False,
) -> DemoResult:
    """The demo pipeline into ``out`` (see the module docstring).

    ``out`` is a run folder (:mod:`toolkit.core.runfolder`) keyed by the configuration: a rerun of
    the same one resumes (each stage skips what is up to date), another one is refused unless
    ``overwrite`` (which empties ``out``). The manifest is committed after the report, so a
    demo that was interrupted reads as incomplete.
    """
    config = config or DemoConfig()
    out = Path(out)
    key = demo_key(config)
    reads = [config.data] if config.data else []
    with open_run(out, DEMO_KIND, key, overwrite=overwrite, reads=reads) as run:
        run.begin()
        result = _run_demo(out, config, progress)
        run.commit(files=["config.json", "metrics.json", result.report.name])
    return result


def demo_key(config: DemoConfig) -> dict[str, Any]:
    """What a demo folder is keyed by: the configuration but the device (``terrain_cell_m``,
    ``change_net`` and ``detail_pairs`` only when set, so demo folders made before the fields
    still resume, every stage's results recomputed or read back; the change network's own run
    folder is keyed by its settings)."""
    late = ("terrain_cell_m", "change_net", "detail_pairs")
    return {k: v for k, v in key_dict(config, late).items() if k != "device"}


def _run_demo(out: Path, config: DemoConfig, progress: bool) -> DemoResult:
    runs = out / "runs"
    data = Path(config.data) if config.data else out / "data"
    stages = Stages()
    write_json(out / "config.json", to_dict(config))
    torch.manual_seed(config.seed)

    sim = stages.run("simulate", lambda: demo_world(data, config, progress))
    truth = "exact" if sim is not None else "data"  # a real dataset has no exact truth
    stacks = stages.run(
        "preprocess", lambda: preprocess(data, config=config.band(), progress=progress)
    )
    realism = stages.run("realism", lambda: steps.realism(data, out, config))
    classifier, descriptor = _train(stages, stacks, runs, config, progress)
    localization = stages.run(
        "evaluate localization",
        lambda: steps.localization(stacks, classifier, descriptor, runs, config, progress),
    )
    if config.localization_z_max_m:
        localization["tall_band"] = _tall_band_localization(stages, data, runs, config, progress)
    kinds = ("exact", "data") if config.data_truth else ("exact",)
    found = _diagnose_pairs(
        stages, stacks, (classifier, descriptor), out, config, truth,
        kinds if sim is not None else ("data",), progress,
    )  # fmt: skip
    pairs = found.pairs
    comparison = {p.name: comparison_table(p, truth) for p in pairs}
    truth_agreement = {
        p.name: agreement(p.truths["data"], p.truths["exact"])
        for p in pairs
        if {"data", "exact"} <= set(p.truths)
    }
    multimap = (
        stages.run("multi-map", lambda: multimap_record(stacks, classifier, config, progress))
        if config.multimap
        else None
    )
    detailed = detailed_pairs(pairs, config.detail_pairs)
    maintenance = (
        stages.run("map maintenance", partial(steps.maintenance, stacks, classifier, descriptor,
                   detailed, out, config, progress))
        if config.maintenance
        else None
    )  # fmt: skip
    metrics = DemoMetrics(
        world=steps.world_record(data, sim),
        realism=realism,
        truth=truth,
        localization=localization,
        pairs={p.name: p.scores for p in pairs},
        presets=found.presets,
        study=found.study,
        sweeps=found.sweeps,
        comparison=comparison,
        truth_agreement=truth_agreement,
        multimap=multimap,
        maintenance=maintenance,
        seconds=stages.seconds,  # the report's time joins it below
    )
    write_json(out / "metrics.json", metrics.to_dict())
    from diagnosis.report.demo_report import write_demo_report

    report = stages.run("report", lambda: write_demo_report(out, stacks, pairs, metrics, data))
    write_json(out / "metrics.json", metrics.to_dict())
    return DemoResult(out, metrics, report, stages.seconds, stages.runs)


def descriptor_train_config(
    config: DemoConfig, localization: bool = False
) -> DescriptorTrainConfig:
    """The demo's descriptor training (also the benchmarks'): ``descriptor_preset`` at
    ``descriptor_epochs`` (``localization``: ``localization_preset`` at ``localization_epochs``),
    every ``train_every``-th map image, the learning curves logged on every 8th held-out and
    query image (information only; ``monitor_every``)."""
    preset = config.localization_preset if localization else config.descriptor_preset
    epochs = config.localization_epochs if localization else config.descriptor_epochs
    return descriptor_config(
        preset,
        train={"epochs": epochs, "seed": config.seed, "device": config.device},
        split={"train_every": config.train_every},
        monitor_every=8,
    )


def _train(
    stages: Stages, stacks: PreprocessResult, runs: Path, config: DemoConfig, progress: bool
) -> tuple[Path, Path]:
    """The place classifier and the retrieval descriptor, trained on the map season (each
    run keyed by its configuration, so a rerun resumes or skips): their best checkpoints."""
    train = TrainConfig(epochs=config.classifier_epochs, seed=config.seed, device=config.device)
    base = ClassifierConfig()
    clf_cfg = replace(base, train=train, split=replace(base.split, train_every=config.train_every))
    clf = stages.run(
        "train classifier",
        lambda: train_classifier(
            stacks,
            keyed(runs, "classifier", clf_cfg),
            clf_cfg,
            resume=True,
            overwrite="stale",
            progress=progress,
        ),
    )
    desc = _descriptor_stage(stages, "train descriptor", "descriptor", stacks, runs,
                             descriptor_train_config(config), progress)  # fmt: skip
    return clf.best_path, desc


def _descriptor_stage(
    stages: Stages,
    stage: str,
    name: str,
    stacks: PreprocessResult,
    runs: Path,
    cfg: DescriptorTrainConfig,
    progress: bool,
) -> Path:
    """Stage ``stage``: a descriptor trained on ``stacks`` into ``runs/<name>-<key>`` (resumed
    or skipped when there); its best checkpoint."""
    run = stages.run(
        stage,
        lambda: train_descriptor(
            stacks, keyed(runs, name, cfg), cfg, resume=True, overwrite="stale", progress=progress
        ),
    )
    return run.best_path


def _tall_band_localization(
    stages: Stages, data: Path, runs: Path, config: DemoConfig, progress: bool
) -> Record:
    """The localization descriptor (issue 17): its own stacks of the same scans with the
    heights up to ``localization_z_max_m`` (``<data>/stacks/tall``), trained on the map season
    there and evaluated beside Scan Context and raw BEV of those stacks. The diagnosed
    localizers keep the change band, where the change truth lies."""
    tall = stages.run(
        "preprocess (tall band)",
        lambda: preprocess(data, data / "stacks" / "tall", config.tall_band(), progress=progress),
    )
    desc = _descriptor_stage(stages, "train localization descriptor", "localization-descriptor",
                             tall, runs, descriptor_train_config(config, localization=True),
                             progress)  # fmt: skip
    record = stages.run(
        "evaluate localization (tall band)",
        lambda: steps.localization(tall, None, desc, runs, config, progress,
                                   name="localization-tall", refine=False),
    )  # fmt: skip
    return {**record, "z_max_m": config.localization_z_max_m, "preset": config.localization_preset}


@dataclass
class _PairRecords:
    """What the per-pair stages found, by pair name (``metrics.json``'s per-pair parts)."""

    pairs: list[PairResult] = field(default_factory=list)
    presets: dict[str, Record] = field(default_factory=dict)
    study: dict[str, dict[str, PairStudy]] = field(default_factory=dict)
    sweeps: dict[str, PairSweeps] = field(default_factory=dict)


def _diagnose_pairs(
    stages: Stages,
    stacks: PreprocessResult,
    models: tuple[Path, Path],
    out: Path,
    config: DemoConfig,
    truth: str,
    kinds: tuple[str, ...],
    progress: bool,
) -> _PairRecords:
    """Per season pair: the map's localizers, the diagnosis, the learned evidence and the
    peer; on the first ``config.detail_pairs`` pairs the diagnosis is scored on every truth of
    ``kinds`` (else on ``truth`` alone), with the paper preset and the sweeps; the study on the
    first pair with ``truth`` only."""
    found = _PairRecords()
    net = None  # the learned evidence's change network, trained on the map season alone
    map_stack = stacks.stacks[stacks.map_session]
    if config.change_net_steps and len(set(map_stack.traversals.tolist())) > 1:
        net_cfg = preset_config(config.change_net, steps=config.change_net_steps, seed=config.seed)
        net = stages.run(
            "change net",
            partial(train_change_net, map_stack, net_cfg,
                    keyed(out / "runs", "change-net", net_cfg), progress=progress),
        )  # fmt: skip
    season_pairs = _pairs(config, list(stacks.stacks))
    detailed = detailed_pairs(season_pairs, config.detail_pairs)
    for map_session, live_session in season_pairs:
        detail = (map_session, live_session) in detailed
        name = pair_name(map_session, live_session)
        folder = out / "pairs" / name.replace("->", "-")
        localizers = stages.run(
            "map localizers",
            partial(steps.map_localizers, stacks, *models, map_session, out / "runs", config,
                    progress),
        )  # fmt: skip
        pair = stages.run(
            "diagnose",
            partial(
                diagnose_pair,
                stacks,
                localizers,
                map_session,
                live_session,
                folder,
                detect_config=steps.detect_config(config, config.live_every),
                truth_kinds=kinds if detail else (truth,),
                progress=progress,
            ),
        )
        found.pairs.append(pair)
        found.presets[name] = stages.run(
            "presets",
            partial(steps.presets, stacks, localizers, pair, folder, config, truth, progress,
                    paper=detail),
        )  # fmt: skip
        if net is not None:  # the learned evidence beside the default (issue 19)
            base = steps.detect_config(config, config.live_every)
            evidence = replace(base.wfm.evidence, kind="learned", model=str(net))
            learned = replace(base, wfm=replace(base.wfm, evidence=evidence))
            rows = stages.run(
                "learned evidence",
                partial(preset_scores, stacks, localizers, pair, folder, {"learned": learned},
                        truth=truth, progress=progress),
            )  # fmt: skip
            for loc, by_preset in rows.items():
                found.presets[name].setdefault(loc, {}).update(by_preset)
        found.presets[name] |= stages.run(  # the ray-casting peer beside the default evidence
            "dufomap peer",
            partial(pair_peers, stacks, localizers, pair, folder / "dufomap",
                    steps.detect_config(config, config.live_every), truth=truth,
                    progress=progress),
        )  # fmt: skip
        if not found.study and truth in pair.truths:
            found.study[name] = stages.run(
                "study", partial(steps.study, stacks, localizers, pair, config, truth)
            )
        if detail:
            found.sweeps[name] = stages.run(
                "sweeps",
                partial(steps.sweeps, stacks, localizers, pair, folder, config, truth, progress),
            )
    return found


def keyed(runs: Path, name: str, config: Any) -> Path:
    """``runs/<name>-<hash of the config>``: a changed configuration trains afresh beside the
    old run instead of refusing to resume it; an unchanged one resumes or skips."""
    return runs / f"{name}-{fingerprint(to_dict(config))[:8]}"
