"""The map-maintenance experiment: localization after updates at several survey fractions.

For one (map, new season) pair and one localizer: localization on the evaluation half with
no update, with ``all`` (every update-half image: the ceiling), and with each selection
method at each survey fraction (``random`` over several seeded draws). Every update sees only the
update half (:mod:`diagnosis.update.halves`); the diagnosis is gathered once and reused by
every survey fraction; each arm is :func:`diagnosis.update.pipeline.update_step`, the step ``mapdiag
update`` runs. Results per arm (its per-image hits) are cached in ``out/arms.json``, so a
rerun skips finished arms and an interrupted one resumes; a classifier arm's checkpoints
are removed once its hits are recorded (the experiment keeps the numbers, ``mapdiag update``
the model). :class:`MaintenanceResult` gives accuracies, the recovered fraction of the
ceiling's gain, and paired-bootstrap intervals of one method's gain over another.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from diagnosis.change.detect import Detection
from diagnosis.localizer.protocol import Localizer
from diagnosis.update.classifier import ClassifierUpdateConfig
from diagnosis.update.evaluate import metric_name
from diagnosis.update.pipeline import diagnose, update_run, update_step
from diagnosis.update.retrieval import IndexUpdateConfig
from diagnosis.update.selection import SelectConfig
from retrieval.localizer import RetrievalLocalizer
from toolkit.core.config import param, replace, to_dict
from toolkit.core.io import read_json, write_json
from toolkit.core.runfolder import fingerprint
from toolkit.image.preprocess import PreprocessResult
from toolkit.score.bootstrap import mean_difference

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MaintenanceConfig:
    survey_fractions: tuple[float, ...] = param(
        (0.05, 0.1, 0.2, 0.4),
        "survey fractions: fractions of the update half to re-survey",
        was=("budgets",),
    )
    methods: tuple[str, ...] = param(("diagnosis", "random", "uniform"), "selections compared")
    random_draws: int = param(3, "seeded draws of the random selection per survey fraction")
    eval_traversals: int = param(1, "last traversals of the new season: the evaluation half")
    bootstrap: int = param(2000, "paired bootstrap resamples over evaluation images")
    selection: SelectConfig = field(default_factory=SelectConfig)
    classifier: ClassifierUpdateConfig = field(default_factory=ClassifierUpdateConfig)
    database: IndexUpdateConfig = field(default_factory=IndexUpdateConfig)

    def __post_init__(self) -> None:
        if not self.survey_fractions or self.random_draws < 1 or self.bootstrap < 100:
            raise ValueError("need survey_fractions, random_draws >= 1 and bootstrap >= 100")


@dataclass
class Arm:
    """One update and its localization on the evaluation half."""

    method: str
    survey_fraction: float
    draw: int
    images: int
    places: int
    hits: np.ndarray  # bool [E]

    @property
    def accuracy(self) -> float:
        return float(self.hits.mean())

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "survey_fraction": self.survey_fraction,
            "draw": self.draw,
            "images": self.images,
            "places": self.places,
            "hits": "".join("1" if h else "0" for h in self.hits),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Arm:
        hits = np.frombuffer(str(d["hits"]).encode(), dtype=np.uint8) == ord("1")
        return cls(
            d["method"],
            float(d["survey_fraction"]),
            int(d["draw"]),
            int(d["images"]),
            int(d["places"]),
            hits,
        )


@dataclass
class MaintenanceResult:
    """Accuracies of every arm of one (pair, localizer), with derived figures."""

    map_session: str
    new_session: str
    localizer: str
    metric: str
    update_images: int
    eval_images: int
    arms: list[Arm]
    evidence: dict[str, Any]
    bootstrap: int = 2000

    def runs(self, method: str, survey_fraction: float | None = None) -> list[Arm]:
        return [
            a
            for a in self.arms
            if a.method == method
            and (survey_fraction is None or abs(a.survey_fraction - survey_fraction) < 1e-9)
        ]

    def hits(self, method: str, survey_fraction: float | None = None) -> np.ndarray:
        """float ``[E]``: per-image success, averaged over the method's draws."""
        return np.mean([a.hits for a in self.runs(method, survey_fraction)], axis=0)

    def accuracy(self, method: str, survey_fraction: float | None = None) -> float:
        return float(self.hits(method, survey_fraction).mean())

    def recovery(self, method: str, survey_fraction: float) -> float:
        """The fraction of ``all``'s gain over no update that ``method`` reaches."""
        gain = self.accuracy("all") - self.accuracy("none")
        return (
            (self.accuracy(method, survey_fraction) - self.accuracy("none")) / gain
            if gain
            else float("nan")
        )

    def gain(self, a: str, b: str, survey_fraction: float) -> tuple[float, float, float]:
        """``(mean, low, high)`` of ``a``'s accuracy gain over ``b`` (paired, 95%)."""
        return mean_difference(
            self.hits(a, survey_fraction), self.hits(b, survey_fraction), resamples=self.bootstrap
        ).as_tuple()

    @property
    def survey_fractions(self) -> list[float]:
        return sorted({a.survey_fraction for a in self.arms if a.method not in ("none", "all")})

    def rows(self) -> list[dict[str, Any]]:
        """One row per survey fraction: accuracy per method, recovery, gains with intervals."""
        out = []
        methods = sorted({a.method for a in self.arms} - {"none", "all"})
        for b in self.survey_fractions:
            row: dict[str, Any] = {"survey_fraction": b}
            for m in methods:
                row[m] = self.accuracy(m, b)
            if "diagnosis" in methods:
                row["recovery"] = self.recovery("diagnosis", b)
                for other in ("random", "uniform"):
                    if other in methods:
                        row[f"gain_vs_{other}"] = list(self.gain("diagnosis", other, b))
            out.append(row)
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "map_session": self.map_session,
            "new_session": self.new_session,
            "localizer": self.localizer,
            "metric": self.metric,
            "update_images": self.update_images,
            "eval_images": self.eval_images,
            "none": self.accuracy("none"),
            "all": self.accuracy("all"),
            "rows": self.rows(),
            "evidence": self.evidence,
        }

    def render(self) -> str:
        head = (
            f"{self.localizer} {self.metric} on the evaluation half ({self.eval_images} images "
            f"of {self.new_session}; map {self.map_session}): no update "
            f"{self.accuracy('none'):.3f}, all {self.update_images} update images "
            f"{self.accuracy('all'):.3f}"
        )
        lines = [
            head,
            f"{'survey':>7}{'diagnosis':>10}{'random':>8}{'uniform':>8}{'recovered':>10}"
            f"{'diag-random [95%]':>24}{'diag-uniform [95%]':>24}",
        ]
        for r in self.rows():
            cells = [f"{100 * r['survey_fraction']:>6.0f}%"]
            cells += [
                f"{r.get(m, float('nan')):>{w}.3f}"
                for m, w in (("diagnosis", 10), ("random", 8), ("uniform", 8))
            ]
            cells.append(f"{r.get('recovery', float('nan')):>10.2f}")
            for k in ("gain_vs_random", "gain_vs_uniform"):
                g = r.get(k)
                cells.append(f"{g[0]:>+8.3f} [{g[1]:+.3f}, {g[2]:+.3f}]" if g else f"{'':>24}")
            lines.append("".join(cells))
        return "\n".join(lines)


def _arm_plan(config: MaintenanceConfig) -> list[tuple[str, float, int]]:
    plan = [("none", 0.0, 0), ("all", 1.0, 0)]
    for b in config.survey_fractions:
        for m in config.methods:
            draws = config.random_draws if m == "random" else 1
            plan += [(m, float(b), d) for d in range(draws)]
    return plan


def _key(config: MaintenanceConfig, **extra: Any) -> str:
    return fingerprint({"config": to_dict(config), **extra})


def maintenance_experiment(
    stacks: PreprocessResult,
    localizer: Localizer,
    new_session: str,
    out: str | Path,
    config: MaintenanceConfig | None = None,
    *,
    checkpoint: str | Path | None = None,
    map_session: str = "",
    others: Mapping[str, Localizer] | None = None,
    detection: Detection | None = None,
    progress: bool = False,
) -> MaintenanceResult:
    """Every arm of the experiment for one localizer (module docstring).

    Args:
        localizer: the map's localizer (classifier: also pass its ``checkpoint``).
        new_session: the new season (driven at least twice).
        out: the experiment folder (``arms.json``, classifier runs while they train).
        others, detection: extra evidence for the diagnosis (:func:`place_evidence`).
    """
    config = config or MaintenanceConfig()
    out = Path(out)
    kind = "retrieval" if isinstance(localizer, RetrievalLocalizer) else "classifier"
    diagnosis = diagnose(
        localizer, stacks.stacks[new_session], config.eval_traversals, config.selection.evidence,
        others=others, detection=detection,
    )  # fmt: skip
    halves, evidence = diagnosis.halves, diagnosis.evidence
    assert evidence is not None  # needed=True
    radius = config.selection.evidence.radius_m
    key = _key(
        config,
        kind=kind,
        checkpoint=str(checkpoint),
        eval=halves.evaluate.tolist(),
        evidence=evidence.to_dict(),
        sources=sorted(others or {}),
    )
    path = out / "arms.json"
    saved = read_json(path) if path.exists() else {}
    done: dict[str, Any] = saved.get("arms", {}) if saved.get("key") == key else {}
    run = update_run(
        stacks, localizer, new_session, halves, checkpoint, config.classifier, config.database,
        radius, where=lambda name: out / "runs" / name, keep=False, progress=progress,
    )  # fmt: skip
    arms: list[Arm] = []
    for method, survey_fraction, draw in _arm_plan(config):
        name = f"{method}-{survey_fraction:g}-{draw}"
        if name not in done:
            if method == "none":
                hits, n_images, n_places = run(None, name), 0, 0
            else:
                # the plan starts with the none arm: the localization before any update
                step = update_step(
                    diagnosis, _arm_selection(config.selection, method, survey_fraction, draw), run,
                    name=name, before=arms[0].hits,
                )  # fmt: skip
                hits, n_images = step.after, len(step.selection.indices)
                n_places = len(step.selection.places)
            done[name] = Arm(method, survey_fraction, draw, n_images, n_places, hits).to_dict()
            write_json(path, {"key": key, "arms": done})
            log.info("%s %s: %s %.3f", kind, name, metric_name(localizer, radius), hits.mean())
        arms.append(Arm.from_dict(done[name]))
    return MaintenanceResult(
        map_session,
        new_session,
        kind,
        metric_name(localizer, radius),
        len(halves.update),
        len(halves.evaluate),
        arms,
        evidence.to_dict(),
        config.bootstrap,
    )


def _arm_selection(
    base: SelectConfig, method: str, survey_fraction: float, draw: int
) -> SelectConfig:
    """The selection of one arm: ``method`` at ``survey_fraction``, seeded per draw."""
    return replace(
        base,
        select=method,
        survey_fraction=min(max(survey_fraction, 1e-9), 1.0),
        seed=base.seed * 1000 + draw,
    )
