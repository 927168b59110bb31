"""The map-maintenance experiment over season pairs, for the demo and the notebooks.

For each (map, new season) pair and both localizers: :func:`maintenance_experiment` with
the diagnosis gathered from every kind of evidence the pipeline has at hand -- the
localizer's own failures, the change maps already made for the pair (their update-half
images only) and, when ``multimap`` is on, the localizers of the *earlier* maps of the
chain (a map is only compared with maps that existed before the new season was driven).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from diagnosis.change.detect import Detection
from diagnosis.localizer.maps import load_localizer
from diagnosis.localizer.protocol import Localizer
from diagnosis.score.experiments import pair_name
from diagnosis.update.experiment import MaintenanceConfig, MaintenanceResult, maintenance_experiment
from toolkit.image.preprocess import PreprocessResult

log = logging.getLogger(__name__)

#: session -> its map's classifier checkpoint; session -> its map's retrieval index folder.
MapFiles = Callable[[str], Path]


def driven_twice(stacks: PreprocessResult, session: str, eval_traversals: int = 1) -> bool:
    return len(np.unique(stacks.stacks[session].traversals)) > eval_traversals


def maintenance_study(
    stacks: PreprocessResult,
    pairs: Sequence[tuple[str, str]],
    out: str | Path,
    *,
    classifier_of: MapFiles,
    index_of: MapFiles,
    descriptor: str | Path,
    config: MaintenanceConfig | None = None,
    detections: Mapping[tuple[str, str], Mapping[str, Detection]] | None = None,
    multimap: bool = True,
    device: str = "auto",
    progress: bool = False,
) -> dict[str, list[MaintenanceResult]]:
    """Results per pair name (``"WI->SP"``, :func:`pair_name`) for both localizers.

    Args:
        classifier_of, index_of: the files of each map session's localizers (built on
            demand, e.g. :func:`diagnosis.localizer.maps.classifier_for_session`).
        descriptor: the retrieval descriptor checkpoint.
        detections: change maps per pair and localizer name (evidence).
    """
    config = config or MaintenanceConfig()
    out = Path(out)
    places_csv = stacks.out / "places.csv"
    results: dict[str, list[MaintenanceResult]] = {}
    for k, (map_session, new_session) in enumerate(pairs):
        if not driven_twice(stacks, new_session, config.eval_traversals):
            log.warning("map maintenance: %s was driven once; pair skipped", new_session)
            continue
        earlier = [m for m, _ in pairs[:k] if m not in (map_session, new_session)]

        def build(kind: str, session: str) -> tuple[Localizer, Path]:
            if kind == "classifier":
                path = classifier_of(session)
                return load_localizer("classifier", path, device=device)[0], path
            loc, _ = load_localizer(
                "retrieval", descriptor, index=index_of(session), places_csv=places_csv,
                device=device,
            )  # fmt: skip
            return loc, Path(descriptor)

        name = pair_name(map_session, new_session)
        results[name] = []
        for kind in ("classifier", "retrieval"):
            localizer, checkpoint = build(kind, map_session)
            others = {s: build(kind, s)[0] for s in dict.fromkeys(earlier)} if multimap else {}
            result = maintenance_experiment(
                stacks,
                localizer,
                new_session,
                out / f"{map_session}_{new_session}" / kind,
                config,
                checkpoint=checkpoint,
                map_session=map_session,
                others=others,
                detection=(detections or {}).get((map_session, new_session), {}).get(kind),
                progress=progress,
            )
            log.info("\n%s", result.render())
            results[name].append(result)
    return results
