"""The demo's steps, each one library call wired to :class:`~diagnosis.demo.DemoConfig`.

:func:`diagnosis.demo.run_demo` runs them in order (its module docstring lists the stages);
each returns the typed record of :mod:`diagnosis.demo_results` that ``metrics.json`` holds, or
what the next step needs (the localizers of a map season).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from diagnosis.change.detect import DetectConfig, LiveConfig
from diagnosis.change.dsl import DSLConfig
from diagnosis.change.multimap import diagnose_maps
from diagnosis.change.wfm import WFMConfig, wfm_preset
from diagnosis.demo_results import PairStudy, PairSweeps, Record, WorldRecord
from diagnosis.localizer.localization import LocalizeConfig, evaluate_localization
from diagnosis.localizer.maps import classifier_for_session, index_for_session
from diagnosis.score.experiments import (
    PairResult,
    ms_sweep,
    pair_study,
    preset_scores,
    strategy_curve,
    th_sweep,
)
from toolkit.core.config import from_dict, replace
from toolkit.core.errors import DatasetError
from toolkit.core.io import read_json, write_json
from toolkit.core.runfolder import file_digest
from toolkit.image.preprocess import PreprocessResult
from toolkit.learn.training import read_metrics

if TYPE_CHECKING:
    from diagnosis.demo_settings import DemoConfig
    from toolkit.sim.realism import RealismStats

log = logging.getLogger(__name__)


def demo_world(data: Path, config: DemoConfig, progress: bool = True) -> Any:
    """The world the demo runs on: simulated into ``data`` (no ``config.data``), the simulated
    world at ``config.data`` with its own recorded configuration (``sim/config.json``; never
    rewritten), or ``None`` for a real dataset root (no ``sim/``: no simulator, no exact truth).

    Raises:
        DatasetError: ``config.data`` holds an incomplete world, or one of another simulator
            version (simulate a new one into another folder).
    """
    from toolkit.sim import SimConfig, simulate
    from toolkit.sim.pipeline import COMPLETE, SIM_VERSION

    if not config.data:
        return simulate(data, config.size, config.seed, progress=progress)
    record = data / "sim" / "config.json"
    if not record.exists():
        return None
    run = read_json(record)
    done = data / "sim" / COMPLETE
    if not done.exists() or read_json(done).get("run") != run:
        raise DatasetError(f"{data}: holds an incomplete simulated world (no {done.name})")
    if run.get("version") != SIM_VERSION:
        raise DatasetError(
            f"{data}: simulated by simulator version {run.get('version')}, this one is "
            f"{SIM_VERSION}; simulate the world again into a new folder"
        )
    config_ = from_dict(SimConfig, run["config"])
    return simulate(data, run["size"], run["seed"], config=config_, progress=progress)


def world_record(data: Path, sim: Any) -> WorldRecord:
    """What ``metrics.json`` says about the world: the simulator's summary, or the root."""
    if sim is None:
        return WorldRecord(str(data), simulated=False)
    from dataclasses import asdict

    summary = {k: v for k, v in asdict(sim).items() if not isinstance(v, np.ndarray)}
    return WorldRecord(str(data), simulated=True, size=sim.size, seed=sim.seed, summary=summary)


def realism(data: Path, out: Path, config: DemoConfig) -> list[RealismStats]:
    """The world's realism rows beside the real scans of shared/data (when present), and the
    figure of a real 32-beam BEV image beside simulated ones (``figures/realism.png``)."""
    from toolkit.render.plotting import plot_image_grid
    from toolkit.sim.realism import default_real_data, realism_rows

    rows, images = realism_rows(data, config.realism_every, default_real_data())
    occ = {r.name: r.occupancy["cpu"] for r in rows}
    order = sorted(images, key=lambda k: "real" not in k)  # real scans first
    plot_image_grid(
        [images[k] for k in order],
        [f"{k}: {100 * occ[k]:.1f}% occupied" for k in order],
        out / "figures" / "realism.png",
    )
    return rows


def detect_config(config: DemoConfig, every: int) -> DetectConfig:
    wfm = WFMConfig(
        windows=config.windows, mask_side=config.mask_side, seed=config.seed, fusion=config.fusion
    )
    return DetectConfig(live=LiveConfig(every=every), wfm=wfm)


def localization(
    stacks: PreprocessResult,
    classifier: Path | None,
    descriptor: Path,
    runs: Path,
    config: DemoConfig,
    progress: bool,
    name: str = "localization",
    refine: bool = True,
) -> Record:
    """The localization tables (:class:`LocalizationReport`'s record), kept in
    ``runs/<name>.json`` under the models' content (no classifier: the descriptor's alone;
    ``refine``: the coarse-to-fine pose table too)."""
    path = runs / f"{name}.json"
    key = {  # the models' content: a retrained model at the same path is another key
        "classifier": file_digest(classifier) if classifier is not None else None,
        "descriptor": file_digest(descriptor),
        "every": config.localize_every,
        "refine": refine,
    }
    if path.exists() and (saved := read_json(path)).get("key") == key:
        return dict(saved["report"])
    index = index_for_session(
        stacks, descriptor, stacks.map_session, descriptor.parent / "index" / stacks.map_session,
        device=config.device, progress=progress,
    )  # fmt: skip
    report = evaluate_localization(
        stacks,
        classifier=classifier,
        descriptor=descriptor,
        index=index,
        config=LocalizeConfig(every=config.localize_every, refine=refine, refine_queries=10),
        device=config.device,
        progress=progress,
    )
    log.info("\n%s", report.render())
    # the descriptor's learning curve (its run's metrics.csv), for the report's table
    record = {
        **report.to_dict(),
        "descriptor_epochs": read_metrics(descriptor.parent / "metrics.csv"),
    }
    write_json(path, {"key": key, "report": record, "text": report.render()})
    return record


def map_localizers(
    stacks: PreprocessResult,
    classifier: Path,
    descriptor: Path,
    map_session: str,
    runs: Path,
    config: DemoConfig,
    progress: bool,
) -> dict[str, Any]:
    """The map season's classifier (fine-tuned on it) and retrieval (its own index)."""
    from diagnosis.localizer.maps import load_localizer

    clf_path = classifier_for_session(
        stacks, classifier, map_session, classifier.parent / f"finetuned-{map_session}",
        epochs=config.finetune_epochs, progress=progress,
    )  # fmt: skip
    index = index_for_session(
        stacks, descriptor, map_session, descriptor.parent / "index" / map_session,
        device=config.device, progress=progress,
    )  # fmt: skip
    clf, _ = load_localizer("classifier", clf_path, device=config.device)
    ret, _ = load_localizer(
        "retrieval", descriptor, index=index, places_csv=stacks.out / "places.csv",
        device=config.device,
    )  # fmt: skip
    return {"classifier": clf, "retrieval": ret}


def presets(
    stacks: PreprocessResult,
    localizers: dict[str, Any],
    pair: PairResult,
    folder: Path,
    config: DemoConfig,
    truth: str,
    progress: bool,
    paper: bool = True,
) -> Record:
    """The default evidence and (``paper``) seed 001's literal settings side by side, with
    intervals."""
    presets = {"default": detect_config(config, config.live_every)}
    if paper:
        wfm = wfm_preset("paper", windows=config.windows, seed=config.seed)
        presets["paper"] = replace(presets["default"], wfm=wfm)
    return preset_scores(stacks, localizers, pair, folder, presets, truth=truth, progress=progress)


def sweep_subset(pair: PairResult, config: DemoConfig, truths: tuple[str, ...]) -> PairResult:
    """The pair's every ``sweep_every``-th live image (of those diagnosed every ``live_every``),
    with those of its truths named."""
    keep = np.arange(len(pair.image_ids))[:: max(1, config.sweep_every // config.live_every)]
    return PairResult(pair.map_session, pair.live_session, pair.image_ids[keep],
                      truths={k: [pair.truths[k][i] for i in keep] for k in truths})  # fmt: skip


def study(
    stacks: PreprocessResult,
    localizers: dict[str, Any],
    pair: PairResult,
    config: DemoConfig,
    truth: str,
) -> dict[str, PairStudy]:
    """Why masked queries fail (the study of notebook 04), on every 2nd image of one pair."""
    sub = sweep_subset(pair, config, (truth,))
    wfm = WFMConfig(windows=config.windows, mask_side=config.mask_side, seed=config.seed)
    return {
        name: PairStudy.of(
            pair_study(stacks, loc, sub, wfm=wfm, sides=config.study_sides, truth=truth)
        )
        for name, loc in localizers.items()
    }


def sweeps(
    stacks: PreprocessResult,
    localizers: dict[str, Any],
    pair: PairResult,
    folder: Path,
    config: DemoConfig,
    truth: str,
    progress: bool,
) -> PairSweeps:
    """MS per localizer, TH on the registration truth, the relevance-feedback strategies."""
    sub = sweep_subset(pair, config, tuple(pair.truths))
    out = PairSweeps()
    base = detect_config(config, config.live_every)
    base = replace(base, wfm=replace(base.wfm, windows=max(8, config.windows // 2)))
    for name, loc in localizers.items():
        out.ms[name] = ms_sweep(
            stacks, loc, sub, config.ms_sweep, folder / name / "ms", base=base, truth=truth,
            progress=progress,
        )  # fmt: skip
        if "data" in pair.truths:
            out.th[name] = th_sweep(pair.detections[name], pair.truths["data"], config.th_sweep)
    out.strategies["classifier"] = strategy_curve(
        localizers["classifier"], stacks, sub, config.query_fractions, folder / "classifier",
        truth=truth, fusion=config.fusion,
    )  # fmt: skip
    out.strategies["retrieval"] = strategy_curve(
        localizers["retrieval"], stacks, sub, (0.1,), folder / "retrieval", truth=truth,
        strategies=("FULL", "RANDOM", DSLConfig().strategy), fusion=config.fusion,
    )  # fmt: skip
    return out


def multimap_record(
    stacks: PreprocessResult, classifier: Path, config: DemoConfig, progress: bool,
    unchanged_kinds: tuple[str, ...] = (),
) -> Record:  # fmt: skip
    """One classifier per season queried with the map season's held-out traversal; on a
    simulated world, scored against each map's exact change amount per place (objects of
    ``unchanged_kinds`` left out of it: a diagnostic)."""
    result = diagnose_maps(
        stacks, classifier, classifier.parent, finetune_epochs=config.finetune_epochs,
        device=config.device, progress=progress,
    )  # fmt: skip
    log.info("\n%s", result.render())
    record = result.to_dict()
    data, _ = stacks.source
    if (data / "sim").exists():
        from diagnosis.change.multimap import change_amounts, score_against_truth
        from toolkit.sim import load_truth

        amounts = change_amounts(
            load_truth(data),
            stacks.places,
            result.places,
            result.maps,
            result.query_session,
            unchanged_kinds=unchanged_kinds,
        )
        record["truth_scores"] = score_against_truth(result, amounts)
    return record


def maintenance(
    stacks: PreprocessResult,
    classifier: Path,
    descriptor: Path,
    pairs: list[PairResult],
    out: Path,
    config: DemoConfig,
    progress: bool,
) -> dict[str, list[Record]]:
    """Update each pair's map with a survey fraction of its live season (skips seasons driven once)."""
    from diagnosis.update.experiment import MaintenanceConfig
    from diagnosis.update.study import maintenance_study

    study = maintenance_study(
        stacks,
        [(p.map_session, p.live_session) for p in pairs],
        out / "maintenance",
        classifier_of=lambda s: classifier_for_session(
            stacks, classifier, s, classifier.parent / f"finetuned-{s}",
            epochs=config.finetune_epochs, progress=progress,
        ),
        index_of=lambda s: index_for_session(
            stacks, descriptor, s, descriptor.parent / "index" / s, device=config.device,
            progress=progress,
        ),
        descriptor=descriptor,
        config=MaintenanceConfig(
            survey_fractions=config.survey_fractions, random_draws=config.maintenance_draws
        ),
        detections={(p.map_session, p.live_session): p.detections for p in pairs},
        device=config.device,
        progress=progress,
    )  # fmt: skip
    return {name: [r.to_dict() for r in results] for name, results in study.items()}
