"""Multi-map mutual diagnosis (seed 001, Sec. II).

``N`` sessions are ``N`` maps with ``N`` localizers, one trained per map. A live query goes to
all of them; the pair (map ``i``, localizer ``i``) is *consistent* when the ground-truth place
is top-ranked. A map is suspect at a place where it is inconsistent while the others are
consistent: no background model is needed, the other maps are the reference. The output is a
place x map inconsistency table and the (place, map) pairs to re-survey.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch

from diagnosis.engine import run_queries
from diagnosis.localizer import Localizer
from toolkit.config import param


@dataclass(frozen=True)
class MultiMapConfig:
    flag_threshold: float = param(0.5, "inconsistency rate above which a (place, map) is flagged")
    min_queries: int = param(3, "queries a place needs before any map is flagged there")
    majority: float = param(0.5, "fraction of the other maps that must be consistent")


@dataclass
class MultiMapResult:
    """Attributes:
    maps: map (session) names, the table's columns.
    places: int64 ``[P]`` the table's rows (places seen by the queries).
    consistent: bool ``[Q, N]`` per query and map: true place top-ranked.
    inconsistency: float ``[P, N]`` rate of "this map fails where the others succeed".
    counts: int64 ``[P]`` queries per place.
    flagged: ``(place, map)`` pairs to re-survey.
    """

    maps: list[str]
    places: np.ndarray
    consistent: np.ndarray
    inconsistency: np.ndarray
    counts: np.ndarray
    flagged: list[tuple[int, str]]

    def render(self) -> str:
        head = f"{'place':>6}{'queries':>9}" + "".join(f"{m:>12}" for m in self.maps)
        lines = [head]
        for k, place in enumerate(self.places):
            cells = "".join(f"{v:>12.2f}" for v in self.inconsistency[k])
            lines.append(f"{place:>6}{self.counts[k]:>9}{cells}")
        lines.append(
            "flagged for re-survey: "
            + (", ".join(f"place {p} in {m}" for p, m in self.flagged) or "none")
        )
        return "\n".join(lines)


def mutual_diagnosis(
    localizers: Mapping[str, Localizer],
    images: torch.Tensor,
    targets: np.ndarray,
    config: MultiMapConfig | None = None,
) -> MultiMapResult:
    """Diagnose ``N`` maps by their localizers' answers to the same live images.

    Args:
        localizers: map name -> localizer trained on that map (same place list for all).
        images: float ``[Q, C, H, W]`` live images.
        targets: ``[Q]`` ground-truth place ids.
    """
    config = config or MultiMapConfig()
    if len(localizers) < 2:
        raise ValueError("mutual diagnosis needs at least two maps")
    names = list(localizers)
    places0 = np.asarray(localizers[names[0]].places)
    for name in names[1:]:
        if not np.array_equal(np.asarray(localizers[name].places), places0):
            raise ValueError(f"localizer of {name!r} answers over a different place list")
    _, h, w = images.shape[1:]
    whole = torch.tensor([[0, 0, h, w]])
    consistent = np.stack(
        [
            (run_queries(loc, images, targets, whole, "keep").ranks[:, 0] == 1).numpy()
            for loc in localizers.values()
        ],
        axis=1,
    )
    n = len(names)
    others_ok = (consistent.sum(1, keepdims=True) - consistent) / (n - 1)
    blame = ~consistent & (others_ok >= config.majority)
    places, inverse, counts = np.unique(
        np.asarray(targets), return_inverse=True, return_counts=True
    )
    table = np.zeros((len(places), n))
    np.add.at(table, inverse, blame.astype(float))
    table /= counts[:, None]
    flagged = [
        (int(places[k]), names[j])
        for k in range(len(places))
        for j in range(n)
        if counts[k] >= config.min_queries and table[k, j] > config.flag_threshold
    ]
    return MultiMapResult(names, places, consistent, table, counts, flagged)
