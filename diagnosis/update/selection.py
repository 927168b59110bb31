"""Which update-half images of a new season to re-survey, within a budget.

The budget is a fraction of the update half's images (the same count for every method, so
methods compare at equal cost). Methods, by name in :data:`SELECTIONS`:

* ``diagnosis``: places ranked by the diagnosis (:mod:`diagnosis.update.place_evidence`),
  the budget spent down that ranking. By default (``unit="image"``) the images are ranked
  by their own failure first, their place's evidence breaking ties; ``unit="place"``
  re-surveys whole places in evidence order (most-failed image first). Measured on the
  small world (seed 0) at a 20% budget, images recover more of the ceiling's gain than
  whole places: classifier SP->SU 0.75 against 0.49, retrieval WI->SP 0.86 against 0.77;
  whole places also skew the classifier's head towards the re-surveyed places (on a weak
  tiny-world classifier they made it worse than no update);
* ``random``: a seeded draw of images, without replacement;
* ``uniform``: images evenly spaced along the update traversals (a sparse re-survey);
* ``all``: every update image, whatever the budget (the ceiling).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from diagnosis.update.halves import Halves
from diagnosis.update.place_evidence import EvidenceConfig, PlaceEvidence
from toolkit.core.config import check_fields, param
from toolkit.core.errors import ConfigError


@dataclass(frozen=True)
class SelectConfig:
    select: Literal["diagnosis", "random", "uniform", "all"] = param(
        "diagnosis", "diagnosis, random, uniform or all"
    )
    survey_fraction: float = param(
        0.2, "fraction of the new season's update-half images to re-survey", "(0, 1]",
        was=("budget",),
    )  # fmt: skip
    unit: Literal["image", "place"] = param(
        "image",
        "diagnosis: images ranked by their place's evidence, then their own failure (image), "
        "or whole places re-surveyed in evidence order (place)",
    )
    spacing_m: float = param(
        0.0, "image unit: first pass skips images this close to one already chosen [m]", ">= 0"
    )
    seed: int = param(0, "seed of the random draw", ">= 0")
    evidence: EvidenceConfig = field(default_factory=EvidenceConfig)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class Selection:
    """The chosen update images (sorted stack indices) and how they were chosen."""

    method: str
    survey_fraction: float
    indices: np.ndarray
    order: np.ndarray  # the images in the order they were chosen
    places: tuple[int, ...]  # the places re-surveyed, in that order

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "survey_fraction": self.survey_fraction,
            "images": len(self.indices),
            "indices": self.indices.tolist(),
            "places": list(self.places),
        }


def budget_count(fraction: float, available: int) -> int:
    """Images a survey fraction buys: ``round(fraction * available)``, at least 1, at most all."""
    if not 0.0 < fraction <= 1.0:
        raise ConfigError(f"survey fraction must be in (0, 1], got {fraction}")
    return int(min(available, max(1, round(fraction * available))))


def diagnosis_order(evidence: PlaceEvidence, config: SelectConfig) -> np.ndarray:
    """The update images in the order the diagnosis spends the budget on them."""
    score = evidence.scores(config.evidence)[
        np.searchsorted(evidence.places, evidence.image_places)
    ]
    # np.lexsort sorts by the last key first; negate for descending, stack order breaks ties.
    keys = (evidence.image_ids, -evidence.image_failure, -score)
    unit = config.unit
    if unit == "image":
        keys = (evidence.image_ids, -score, -evidence.image_failure)
    order = np.lexsort(keys)
    if unit == "image" and config.spacing_m > 0 and evidence.image_xy is not None:
        order = spread(order, evidence.image_xy, config.spacing_m)
    return evidence.image_ids[order]


def spread(order: np.ndarray, xy: np.ndarray, spacing_m: float) -> np.ndarray:
    """``order`` with, first, the images no closer than ``spacing_m`` to an earlier pick
    (in order), then the rest in order: near-duplicates along the route wait their turn."""
    first, rest = [], []
    picked = np.empty((0, 2))
    for i in order:
        if len(picked) and np.min(np.linalg.norm(picked - xy[i], axis=1)) < spacing_m:
            rest.append(i)
        else:
            first.append(i)
            picked = np.vstack([picked, xy[i][None]])
    return np.asarray(first + rest, dtype=np.int64)


def _diagnosis(
    halves: Halves, n: int, config: SelectConfig, evidence: PlaceEvidence | None
) -> np.ndarray:
    if evidence is None:
        raise ConfigError("selection by diagnosis needs the place evidence")
    if not np.array_equal(evidence.image_ids, halves.update):
        raise ValueError("the evidence was gathered on other images than the update half")
    return diagnosis_order(evidence, config)[:n]


def _random(halves: Halves, n: int, config: SelectConfig, _: PlaceEvidence | None) -> np.ndarray:
    rng = np.random.default_rng(config.seed)
    return rng.choice(halves.update, size=n, replace=False)


def _uniform(halves: Halves, n: int, config: SelectConfig, _: PlaceEvidence | None) -> np.ndarray:
    u = len(halves.update)
    return halves.update[((np.arange(n) + 0.5) * u / n).astype(np.int64)]


def _all(halves: Halves, n: int, config: SelectConfig, _: PlaceEvidence | None) -> np.ndarray:
    return halves.update.copy()


#: method name -> (halves, image count, config, evidence) -> chosen stack indices, in order.
SELECTIONS: dict[str, Callable[[Halves, int, SelectConfig, PlaceEvidence | None], np.ndarray]] = {
    "diagnosis": _diagnosis,
    "random": _random,
    "uniform": _uniform,
    "all": _all,
}


def select_images(
    halves: Halves,
    config: SelectConfig,
    stack_places: np.ndarray,
    evidence: PlaceEvidence | None = None,
) -> Selection:
    """Spend ``config.survey_fraction`` of the update half with ``config.select`` (module docstring).

    Args:
        halves: the new session's update / evaluation halves.
        config: method, survey fraction, seed, evidence weights.
        stack_places: int ``[N]`` place id of every image of the new session's stack.
        evidence: the diagnosis (needed by ``diagnosis`` only).
    """
    if config.select not in SELECTIONS:
        raise ConfigError(f"unknown selection {config.select!r}; choose from {list(SELECTIONS)}")
    n = (
        len(halves.update)
        if config.select == "all"
        else budget_count(config.survey_fraction, len(halves.update))
    )
    order = np.asarray(SELECTIONS[config.select](halves, n, config, evidence), dtype=np.int64)
    halves.check_unseen(order, f"selection {config.select!r}")
    places = tuple(dict.fromkeys(int(p) for p in np.asarray(stack_places)[order]))
    fraction = 1.0 if config.select == "all" else config.survey_fraction
    return Selection(config.select, fraction, np.sort(order), order, places)
