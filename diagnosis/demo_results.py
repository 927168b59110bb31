"""What ``mapdiag demo`` measured, typed: :class:`DemoMetrics` is ``metrics.json``.

The demo (:mod:`diagnosis.demo`) fills these and the report (:mod:`diagnosis.report.demo_report`)
reads them; ``to_dict()`` writes ``metrics.json`` with the keys it always had. The records
other modules make (a pair's scores, the protocol's presets, the localization tables, the
multi-map and maintenance results) stay in the JSON form of their own ``to_dict()``
(:data:`Record`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from diagnosis.evidence.study import WindowStudy
    from toolkit.sim.realism import RealismStats

#: A JSON-ready record made by another module's ``to_dict()`` (or a scoring function).
Record = dict[str, Any]


@dataclass(frozen=True)
class WorldRecord:
    """The world the demo ran on: a simulated one (its size, seed and the simulator's
    summary) or a dataset root (``simulated`` false, no simulator truth)."""

    data: str
    simulated: bool
    size: str | None = None
    seed: int | None = None
    summary: Record = field(default_factory=dict)

    def to_dict(self) -> Record:
        if not self.simulated:
            return {"data": self.data, "simulated": False}
        return {"data": self.data, "simulated": True, "size": self.size, "seed": self.seed,
                "summary": self.summary}  # fmt: skip


@dataclass(frozen=True)
class PairStudy:
    """Why masked queries fail, for one localizer on one pair
    (:func:`diagnosis.score.experiments.pair_study`): the per-window ``study`` (figures only,
    not in ``metrics.json``), the Spearman ``correlations`` and the ``localizability``."""

    study: WindowStudy
    correlations: dict[str, float]
    localizability: list[dict[str, float | str]]

    @classmethod
    def of(cls, record: Record) -> PairStudy:
        return cls(record["study"], record["correlations"], record["localizability"])

    def to_dict(self) -> Record:
        return {"correlations": self.correlations, "localizability": self.localizability}


@dataclass
class PairSweeps:
    """One pair's sweeps, each by localizer: the mask side MS (rows of ``ms``, ``cell_map``,
    ``region_ap``), the truth threshold TH (rows of ``th``, ``cell_map``,
    ``cell_positive_rate``; registration truth only) and the relevance-feedback strategies."""

    ms: dict[str, list[Record]] = field(default_factory=dict)
    th: dict[str, list[Record]] = field(default_factory=dict)
    strategies: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> Record:
        return {"ms": self.ms, "th": self.th, "strategies": self.strategies}


@dataclass
class DemoMetrics:
    """Everything ``metrics.json`` holds; pairs are keyed by their name (``WI->SP``).

    Attributes:
        truth: the truth the results are scored on: "exact" (a simulated world) or "data"
            (registration-based, a real dataset).
        pairs: per pair, per localizer, per truth kind: :func:`score_detection`'s record.
        study: per pair (the first scored one only), per localizer.
        truth_agreement: per pair with both truths, the registration truth vs the exact one.
        multimap, maintenance: None when the configuration turned them off.
        seconds: wall time per stage (summed over pairs).
    """

    world: WorldRecord
    realism: list[RealismStats]
    truth: str
    localization: Record
    pairs: dict[str, dict[str, dict[str, Record]]]
    presets: dict[str, Record]
    study: dict[str, dict[str, PairStudy]]
    sweeps: dict[str, PairSweeps]
    comparison: dict[str, Record]
    truth_agreement: dict[str, Record]
    multimap: Record | None
    maintenance: dict[str, list[Record]] | None
    seconds: dict[str, float]

    def to_dict(self) -> Record:
        """``metrics.json``: the keys (and their order) of the demo before it was typed."""
        return {
            "world": self.world.to_dict(),
            "realism": [r.to_dict() for r in self.realism],
            "truth": self.truth,
            "localization": self.localization,
            "pairs": self.pairs,
            "presets": self.presets,
            "study": {
                pair: {loc: s.to_dict() for loc, s in per.items()}
                for pair, per in self.study.items()
            },
            "sweeps": {pair: s.to_dict() for pair, s in self.sweeps.items()},
            "comparison": self.comparison,
            "truth_agreement": self.truth_agreement,
            "multimap": self.multimap,
            "maintenance": self.maintenance,
            "seconds": self.seconds,
        }
