"""``mapdiag demo``: the whole pipeline on the synthetic world, from nothing to a report.

The steps (each skips when its outputs are up to date, so a rerun resumes)::

    simulate -> preprocess -> train classifier -> train descriptor -> index the map
    -> evaluate localization -> per season pair: map localizers, WFM with both localizers,
       exact + registration truth, scores, MS / TH sweeps, relevance-feedback strategies
    -> classifier vs retrieval -> multi-map mutual diagnosis -> report.html + metrics.json

``run_demo(out, config)`` is what the CLI and the notebooks call; :data:`DEMO_PRESETS` holds
the full (small world) and ``quick`` (tiny world) settings.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Literal, TypeVar

import numpy as np
import torch

from diagnosis.change.compare import comparison_table
from diagnosis.change.detect import DetectConfig, LiveConfig
from diagnosis.change.dsl import DSLConfig
from diagnosis.change.fusion import FusionConfig
from diagnosis.change.multimap import diagnose_maps
from diagnosis.change.wfm import WFMConfig, wfm_preset
from diagnosis.localizer.classifier import ClassifierConfig
from diagnosis.localizer.localization import LocalizeConfig, evaluate_localization
from diagnosis.localizer.maps import classifier_for_session, index_for_session
from diagnosis.localizer.train_classifier import train_classifier
from diagnosis.score.experiments import (
    PairResult,
    diagnose_pair,
    ms_sweep,
    pair_name,
    pair_study,
    preset_scores,
    strategy_curve,
    th_sweep,
)
from retrieval.train import descriptor_config, train_descriptor
from toolkit.core.config import check_fields, from_dict, param, replace, to_dict
from toolkit.core.errors import ConfigError, DatasetError
from toolkit.core.io import read_json, write_json
from toolkit.core.runfolder import file_digest, fingerprint, open_run
from toolkit.image.preprocess import PreprocessResult, preprocess
from toolkit.learn.training import TrainConfig
from toolkit.score.metrics import agreement

log = logging.getLogger(__name__)
T = TypeVar("T")

NCLT_PAIRS = ("2012-01-22:2012-03-31", "2012-03-31:2012-08-04", "2012-08-04:2012-11-17")


@dataclass(frozen=True)
class DemoConfig:
    size: str = param("small", "synthetic world size: tiny, small, full")
    seed: int = param(0, "seed of the world and of every model", ">= 0")
    data: str = param(
        "", "an existing dataset root to run on: a simulated world, or an NCLT-layout folder"
    )
    device: Literal["auto", "cpu", "cuda"] = param("auto", "auto, cpu or cuda")
    pairs: tuple[str, ...] = param(NCLT_PAIRS, "season pairs MAP:LIVE (seed 001's WI-SP, ...)")
    classifier_epochs: int = param(6, "classifier training epochs (map season)", ">= 1")
    descriptor_epochs: int = param(2, "descriptor training epochs (map season)", ">= 1")
    finetune_epochs: int = param(2, "classifier epochs on another map season (map update)", ">= 1")
    train_every: int = param(2, "train on every k-th map image (neighbours 2 m apart)", ">= 1")
    live_every: int = param(12, "diagnose every k-th live image in a place class", ">= 1")
    sweep_every: int = param(24, "MS sweep and strategies: every k-th live image", ">= 1")
    localize_every: int = param(4, "localization tables: every k-th query image", ">= 1")
    windows: int = param(32, "WFM windows per live image", ">= 1")
    mask_side: int = param(50, "WFM window side MS [px] (seed 001's 100 at 256 px)", ">= 1")
    ms_sweep: tuple[int, ...] = param(
        (25, 50, 75, 100), "MS sweep [px] (seed 001's 50..200 at 256 px)", ">= 1"
    )
    th_sweep: tuple[float, ...] = param((4.0, 8.0, 20.0, 40.0, 60.0), "TH sweep [%]", "[0, 100]")
    budgets: tuple[float, ...] = param((0.05, 0.1, 0.2), "relevance-feedback budgets", "(0, 1]")
    data_truth: bool = param(True, "also make registration-based ground truth")
    multimap: bool = param(True, "run multi-map mutual diagnosis (one classifier per season)")
    maintenance: bool = param(
        True, "map maintenance: update each map with a budget of the next season (driven twice)"
    )
    maintenance_budgets: tuple[float, ...] = param(
        (0.05, 0.1, 0.2, 0.4), "map maintenance budgets (fractions of the update half)", "(0, 1]"
    )
    maintenance_draws: int = param(2, "map maintenance: random draws per budget", ">= 1")
    realism_every: int = param(40, "realism table: every k-th scan of each session", ">= 1")
    study_sides: tuple[int, ...] = param(
        (25, 50, 75, 100), "study: mask sides [px] whose localizability is measured", ">= 1"
    )
    fusion: FusionConfig = field(default_factory=FusionConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        from toolkit.sim.config import SIM_PRESETS

        if self.size not in SIM_PRESETS:
            raise ConfigError(f"size {self.size!r} is not a world preset {sorted(SIM_PRESETS)}")
        counts = ("classifier_epochs", "descriptor_epochs", "finetune_epochs", "train_every",
                  "live_every", "sweep_every", "localize_every", "windows", "mask_side",
                  "realism_every")  # fmt: skip
        for name in counts:
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if min(self.ms_sweep, default=1) < 1 or min(self.th_sweep, default=1.0) <= 0:
            raise ConfigError(f"ms_sweep {self.ms_sweep} and th_sweep {self.th_sweep} must be > 0")
        if not all(0.0 < b <= 1.0 for b in self.budgets):
            raise ConfigError(f"budgets must be fractions in (0, 1], got {self.budgets}")
        bad = [p for p in self.pairs if not all(p.partition(":")[::2])]
        if bad:
            raise ConfigError(f"pairs must read MAP:LIVE (e.g. 2012-01-22:2012-03-31), got {bad}")
        if self.data and not Path(self.data).is_dir():
            raise ConfigError(f"data {self.data}: does not exist (give a dataset root folder)")


DEMO_PRESETS: dict[str, dict[str, Any]] = {
    "full": {},
    "quick": {
        "size": "tiny",
        "realism_every": 12,
        "study_sides": (25, 75),
        "classifier_epochs": 6,
        "descriptor_epochs": 2,
        "finetune_epochs": 1,
        "train_every": 1,
        "live_every": 6,
        "sweep_every": 12,
        "windows": 16,
        "ms_sweep": (25, 50, 75),
        "th_sweep": (8.0, 20.0, 40.0),
        "budgets": (0.1, 0.3),
        "multimap": False,
    },
}


def demo_config(preset: str = "full", **overrides: Any) -> DemoConfig:
    return from_dict(DemoConfig, {**to_dict(DemoConfig()), **DEMO_PRESETS[preset], **overrides})


@dataclass
class DemoResult:
    out: Path
    metrics: dict[str, Any]
    report: Path
    seconds: dict[str, float]


class Stages:
    """Runs named steps, logs and times them (the report shows the timings)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    def run(self, name: str, step: Callable[[], T]) -> T:
        log.info("demo: %s", name)
        t0 = time.perf_counter()
        value = step()
        self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0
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
    key = {k: v for k, v in to_dict(config).items() if k != "device"}
    reads = [config.data] if config.data else []
    with open_run(out, DEMO_KIND, key, overwrite=overwrite, reads=reads) as run:
        run.begin()
        result = _run_demo(out, config, progress)
        run.commit(files=["config.json", "metrics.json", result.report.name])
    return result


def _run_demo(out: Path, config: DemoConfig, progress: bool) -> DemoResult:
    runs = out / "runs"
    data = Path(config.data) if config.data else out / "data"
    stages = Stages()
    write_json(out / "config.json", to_dict(config))
    torch.manual_seed(config.seed)

    sim = stages.run("simulate", lambda: demo_world(data, config, progress))
    truth = "exact" if sim is not None else "data"  # a real dataset has no exact truth
    kinds = ("exact", "data") if config.data_truth else ("exact",)
    stacks = stages.run("preprocess", lambda: preprocess(data, progress=progress))
    realism = stages.run("realism", lambda: _realism(data, out, config))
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
    desc_cfg = descriptor_config(
        "cpu",
        train={"epochs": config.descriptor_epochs, "seed": config.seed, "device": config.device},
        split={"train_every": config.train_every},
    )
    desc = stages.run(
        "train descriptor",
        lambda: train_descriptor(
            stacks,
            keyed(runs, "descriptor", desc_cfg),
            desc_cfg,
            resume=True,
            overwrite="stale",
            progress=progress,
        ),
    )
    localization = stages.run(
        "evaluate localization",
        lambda: _localization(stacks, clf.best_path, desc.best_path, runs, config, progress),
    )

    pairs: list[PairResult] = []
    sweeps: dict[str, Any] = {}
    presets: dict[str, Any] = {}
    studies: dict[str, Any] = {}
    for map_session, live_session in _pairs(config, list(stacks.stacks)):
        name = pair_name(map_session, live_session)
        folder = out / "pairs" / name.replace("->", "-")
        localizers = stages.run(
            "map localizers",
            partial(
                _map_localizers, stacks, clf.best_path, desc.best_path, map_session, runs, config,
                progress,
            ),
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
                detect_config=_detect_config(config, config.live_every),
                truth_kinds=kinds if sim is not None else ("data",),
                progress=progress,
            ),
        )
        pairs.append(pair)
        presets[name] = stages.run(
            "presets", partial(_presets, stacks, localizers, pair, folder, config, truth, progress)
        )
        if not studies and truth in pair.truths:
            studies[name] = stages.run(
                "study", partial(_study, stacks, localizers, pair, config, truth)
            )
        sweeps[name] = stages.run(
            "sweeps", partial(_sweeps, stacks, localizers, pair, folder, config, truth, progress)
        )
    comparison = {p.name: comparison_table(p, truth) for p in pairs}
    truth_agreement = {
        p.name: agreement(p.truths["data"], p.truths["exact"])
        for p in pairs
        if {"data", "exact"} <= set(p.truths)
    }
    multimap = (
        stages.run("multi-map", lambda: multimap_record(stacks, clf.best_path, config, progress))
        if config.multimap
        else None
    )
    maintenance = (
        stages.run("map maintenance", partial(_maintenance, stacks, clf.best_path, desc.best_path,
                   pairs, out, config, progress))
        if config.maintenance
        else None
    )  # fmt: skip
    metrics = {
        "world": _world_record(data, sim),
        "realism": realism,
        "truth": truth,
        "localization": localization,
        "pairs": {p.name: p.scores for p in pairs},
        "presets": presets,
        "study": {
            k: {
                n: {"correlations": v["correlations"], "localizability": v["localizability"]}
                for n, v in per.items()
            }
            for k, per in studies.items()
        },
        "sweeps": sweeps,
        "comparison": comparison,
        "truth_agreement": truth_agreement,
        "multimap": multimap,
        "maintenance": maintenance,
        "seconds": stages.seconds,
    }
    write_json(out / "metrics.json", metrics)
    from diagnosis.report.demo_report import write_demo_report

    report = stages.run(
        "report",
        lambda: write_demo_report(out, stacks, pairs, metrics, config, stages.seconds, studies),
    )
    metrics["seconds"] = stages.seconds
    write_json(out / "metrics.json", metrics)
    return DemoResult(out, metrics, report, stages.seconds)


def _realism(data: Path, out: Path, config: DemoConfig) -> list[dict[str, Any]]:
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
    return [r.to_dict() for r in rows]


def keyed(runs: Path, name: str, config: Any) -> Path:
    """``runs/<name>-<hash of the config>``: a changed configuration trains afresh beside the
    old run instead of refusing to resume it; an unchanged one resumes or skips."""
    return runs / f"{name}-{fingerprint(to_dict(config))[:8]}"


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


def _world_record(data: Path, sim: Any) -> dict[str, Any]:
    """What ``metrics.json`` says about the world: the simulator's summary, or the root."""
    if sim is None:
        return {"data": str(data), "simulated": False}
    from dataclasses import asdict

    summary = {k: v for k, v in asdict(sim).items() if not isinstance(v, np.ndarray)}
    return {"data": str(data), "simulated": True, "size": sim.size, "seed": sim.seed,
            "summary": summary}  # fmt: skip


def _presets(
    stacks: PreprocessResult,
    localizers: dict[str, Any],
    pair: PairResult,
    folder: Path,
    config: DemoConfig,
    truth: str,
    progress: bool,
) -> dict[str, Any]:
    """The default evidence and seed 001's literal settings side by side, with intervals."""
    default = _detect_config(config, config.live_every)
    paper = replace(default, wfm=wfm_preset("paper", windows=config.windows, seed=config.seed))
    return preset_scores(
        stacks, localizers, pair, folder, {"default": default, "paper": paper}, truth=truth,
        progress=progress,
    )  # fmt: skip


def _sweep_subset(pair: PairResult, config: DemoConfig, truths: tuple[str, ...]) -> PairResult:
    """The pair's every ``sweep_every``-th live image (of those diagnosed every ``live_every``),
    with those of its truths named."""
    keep = np.arange(len(pair.image_ids))[:: max(1, config.sweep_every // config.live_every)]
    return PairResult(pair.map_session, pair.live_session, pair.image_ids[keep],
                      truths={k: [pair.truths[k][i] for i in keep] for k in truths})  # fmt: skip


def _study(
    stacks: PreprocessResult,
    localizers: dict[str, Any],
    pair: PairResult,
    config: DemoConfig,
    truth: str,
) -> dict[str, Any]:
    """Why masked queries fail (the study of notebook 04), on every 2nd image of one pair."""
    sub = _sweep_subset(pair, config, (truth,))
    wfm = WFMConfig(windows=config.windows, mask_side=config.mask_side, seed=config.seed)
    return {
        name: pair_study(stacks, loc, sub, wfm=wfm, sides=config.study_sides, truth=truth)
        for name, loc in localizers.items()
    }


def _detect_config(config: DemoConfig, every: int) -> DetectConfig:
    wfm = WFMConfig(
        windows=config.windows, mask_side=config.mask_side, seed=config.seed, fusion=config.fusion
    )
    return DetectConfig(live=LiveConfig(every=every), wfm=wfm)


def _localization(
    stacks: PreprocessResult,
    classifier: Path,
    descriptor: Path,
    runs: Path,
    config: DemoConfig,
    progress: bool,
) -> dict[str, Any]:
    path = runs / "localization.json"
    key = {  # the models' content: a retrained model at the same path is another key
        "classifier": file_digest(classifier),
        "descriptor": file_digest(descriptor),
        "every": config.localize_every,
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
        config=LocalizeConfig(every=config.localize_every, refine=True, refine_queries=10),
        device=config.device,
        progress=progress,
    )
    log.info("\n%s", report.render())
    write_json(path, {"key": key, "report": report.to_dict(), "text": report.render()})
    return report.to_dict()


def _map_localizers(
    stacks: PreprocessResult,
    classifier: Path,
    descriptor: Path,
    map_session: str,
    runs: Path,
    config: DemoConfig,
    progress: bool,
) -> dict[str, Any]:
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


def _sweeps(
    stacks: PreprocessResult,
    localizers: dict[str, Any],
    pair: PairResult,
    folder: Path,
    config: DemoConfig,
    truth: str,
    progress: bool,
) -> dict[str, Any]:
    sub = _sweep_subset(pair, config, tuple(pair.truths))
    out: dict[str, Any] = {"ms": {}, "th": {}, "strategies": {}}
    base = _detect_config(config, config.live_every)
    base = replace(base, wfm=replace(base.wfm, windows=max(8, config.windows // 2)))
    for name, loc in localizers.items():
        out["ms"][name] = ms_sweep(
            stacks, loc, sub, config.ms_sweep, folder / name / "ms", base=base, truth=truth,
            progress=progress,
        )  # fmt: skip
        if "data" in pair.truths:
            out["th"][name] = th_sweep(pair.detections[name], pair.truths["data"], config.th_sweep)
    out["strategies"]["classifier"] = strategy_curve(
        localizers["classifier"], stacks, sub, config.budgets, folder / "classifier",
        truth=truth, fusion=config.fusion,
    )  # fmt: skip
    retrieval_dsl = strategy_curve(
        localizers["retrieval"], stacks, sub, (0.1,), folder / "retrieval", truth=truth,
        strategies=("FULL", "RANDOM", DSLConfig().strategy), fusion=config.fusion,
    )  # fmt: skip
    out["strategies"]["retrieval"] = retrieval_dsl
    return out


def multimap_record(
    stacks: PreprocessResult, classifier: Path, config: DemoConfig, progress: bool
) -> dict[str, Any]:
    """One classifier per season queried with the map season's held-out traversal; on a
    simulated world, scored against each map's exact change amount per place."""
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
            load_truth(data), stacks.places, result.places, result.maps, result.query_session
        )
        record["truth_scores"] = score_against_truth(result, amounts)
    return record


def _maintenance(
    stacks: PreprocessResult,
    classifier: Path,
    descriptor: Path,
    pairs: list[PairResult],
    out: Path,
    config: DemoConfig,
    progress: bool,
) -> dict[str, Any]:
    """Update each pair's map with a budget of its live season (skips seasons driven once)."""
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
            budgets=config.maintenance_budgets, random_draws=config.maintenance_draws
        ),
        detections={(p.map_session, p.live_session): p.detections for p in pairs},
        device=config.device,
        progress=progress,
    )  # fmt: skip
    return {name: [r.to_dict() for r in results] for name, results in study.items()}
