"""Multi-map mutual diagnosis (seed 001, Sec. II).

``N`` sessions are ``N`` maps with ``N`` localizers, one trained per map. A live query goes to
all of them; the pair (map ``i``, localizer ``i``) is *consistent* when the ground-truth place
is top-ranked. A map is suspect at a place where it is inconsistent while the others are
consistent: no background model is needed, the other maps are the reference. The output is a
place x map inconsistency table and the (place, map) pairs to re-survey.

:func:`mutual_diagnosis` works on localizers and images; :func:`diagnose_maps` builds the
localizers (one classifier per session) and the query set from a preprocess folder, for the
demo, ``mapdiag multimap`` and the notebooks; :func:`multimap_run` is the command's: its
``--out`` is a run folder (:func:`toolkit.core.runfolder.open_run`, kind ``multimap``: locked,
keyed by the configuration, the sessions, the query and the base classifier's content,
committed last), so another configuration into the same folder is refused unless
``overwrite``, and a rerun of the same one reads the result back. ``by="evidence"`` (issue 19)
answers with change evidence instead of localization, on each place's own ground
(:mod:`diagnosis.change.multimap_ground`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, get_args

import numpy as np
import torch

from diagnosis.evidence.engine import run_queries
from diagnosis.evidence.registry import EvidenceConfig
from diagnosis.localizer.protocol import Localizer
from toolkit.core.config import check_fields, param, to_dict
from toolkit.core.errors import ConfigError
from toolkit.core.io import read_json, write_json
from toolkit.core.runfolder import Overwrite, content_id, file_digest, open_run
from toolkit.image.places import PlaceTable
from toolkit.image.preprocess import PREPROCESS_KIND, PreprocessResult, open_stacks
from toolkit.score.ap import average_precision

if TYPE_CHECKING:
    from diagnosis.localizer.localization import QuerySet
    from toolkit.sim import WorldTruth

#: The run-folder kind of ``mapdiag multimap``'s output (:func:`multimap_run`).
MULTIMAP_KIND = "multimap"
RESULT = "multimap.json"
#: what each map answers (:func:`diagnose_maps`)
By = Literal["localization", "evidence", "pixels"]
BY: tuple[str, ...] = get_args(By)


@dataclass(frozen=True)
class MultiMapConfig:
    flag_threshold: float = param(
        0.5, "inconsistency rate above which a (place, map) is flagged", "[0, 1]"
    )
    min_queries: int = param(3, "queries a place needs before any map is flagged there", ">= 1")
    majority: float = param(0.5, "fraction of the other maps that must be consistent", "[0, 1]")

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass
class MultiMapResult:
    """Attributes:
    maps: map (session) names, the table's columns.
    places: int64 ``[P]`` the table's rows (places seen by the queries).
    consistent: bool ``[Q, N]`` per query and map: true place top-ranked.
    inconsistency: float ``[P, N]`` rate of "this map fails where the others succeed".
    counts: int64 ``[P]`` queries per place.
    flagged: ``(place, map)`` pairs to re-survey.
    query_set: what the queries were (e.g. ``"2012-01-22 held-out"``), if known.
    """

    maps: list[str]
    places: np.ndarray
    consistent: np.ndarray
    inconsistency: np.ndarray
    counts: np.ndarray
    flagged: list[tuple[int, str]]
    query_set: str = ""

    @property
    def query_session(self) -> str:
        """The session the queries came from (the first word of ``query_set``)."""
        return self.query_set.split(" ")[0]

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (the demo's ``metrics.json`` and ``multimap.json``)."""
        return {
            "query_set": self.query_set,
            "maps": self.maps,
            "places": self.places.tolist(),
            "inconsistency": self.inconsistency.tolist(),
            "counts": self.counts.tolist(),
            "flagged": [list(f) for f in self.flagged],
            "text": self.render(),
        }

    @classmethod
    def from_dict(cls, record: Mapping[str, Any]) -> MultiMapResult:
        """The result as ``multimap.json`` holds it (:func:`diagnose_maps` writes it)."""
        n = len(record["maps"])
        return cls(
            list(record["maps"]),
            np.asarray(record["places"], dtype=np.int64),
            np.asarray(record.get("consistent", []), dtype=bool).reshape(-1, n),
            np.asarray(record["inconsistency"], dtype=float).reshape(-1, n),
            np.asarray(record["counts"], dtype=np.int64),
            [(int(p), str(m)) for p, m in record["flagged"]],
            str(record.get("query_set", "")),
        )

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
        raise ConfigError(f"mutual diagnosis needs at least two maps, got {list(localizers)}")
    names = list(localizers)
    places0 = np.asarray(localizers[names[0]].places)
    for name in names[1:]:
        if not np.array_equal(np.asarray(localizers[name].places), places0):
            raise ConfigError(f"localizer of {name!r} answers over a different place list")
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


def diagnose_maps(
    stacks: str | Path | PreprocessResult,
    classifier: str | Path,
    run_dir: str | Path,
    *,
    sessions: Sequence[str] | None = None,
    query: str | None = None,
    finetune_epochs: int = 2,
    config: MultiMapConfig | None = None,
    by: By = "localization",
    evidence: EvidenceConfig | None = None,
    device: str = "auto",
    progress: bool = True,
) -> MultiMapResult:
    """Mutual diagnosis of the sessions of a preprocess folder, each one a map.

    Args:
        stacks: a ``mapdiag preprocess`` folder (or its result).
        classifier: the base classifier checkpoint (trained on its header's map session).
        run_dir: where the other sessions' classifiers are fine-tuned from it (``finetuned-
            <session>``, reused when done: :func:`diagnosis.localizer.maps.classifier_for_session`), and
            where the result goes (``multimap.json``).
        sessions: the maps (default: every session).
        query: the query session (default: the held-out traversal of the stacks' map session,
            which no classifier trained on); the map session's name means its held-out part.
        finetune_epochs: epochs of each fine-tuning.
        by: what each map answers: ``localization`` (its classifier's top-1, the seed's),
            ``evidence`` (the change ``evidence`` of the queries against the map's own twins,
            through its classifier, on each place's own ground:
            :func:`diagnosis.change.multimap_ground.ground_diagnosis`) or ``pixels`` (the raw
            twin pixel difference there, no classifier).
        evidence: ``by="evidence"``'s kind (default: the default evidence).
    """
    from diagnosis.change.multimap_ground import GroundConfig, ground_diagnosis
    from diagnosis.localizer.classifier import ClassifierLocalizer
    from diagnosis.localizer.maps import classifier_for_session

    if by not in BY:
        raise ConfigError(f"by must be one of {BY} (got {by!r})")
    stacks = stacks if isinstance(stacks, PreprocessResult) else open_stacks(stacks)
    names = _sessions(stacks, sessions)
    held_out = held_out_queries(stacks, query)  # an unknown query is refused before training
    if by == "pixels":
        result = ground_diagnosis(stacks, {s: (None, None) for s in names}, query=query,
                                  config=config)  # fmt: skip
        return _written(result, run_dir)
    locs: dict[str, Localizer] = {}
    for session in names:
        path = classifier_for_session(
            stacks, classifier, session, Path(run_dir) / f"finetuned-{session}",
            epochs=finetune_epochs, progress=progress,
        )  # fmt: skip
        locs[session] = ClassifierLocalizer.load(path, device)
    if by == "evidence":
        kind = evidence or EvidenceConfig()
        result = ground_diagnosis(stacks, {s: (kind, locs[s]) for s in names}, query=query,
                                  ground=GroundConfig(twins=kind.twins), config=config)  # fmt: skip
        return _written(result, run_dir)
    images = torch.from_numpy(held_out.stack.float_images(held_out.indices))
    result = mutual_diagnosis(locs, images, held_out.stack.places[held_out.indices], config)
    result.query_set = held_out.name
    return _written(result, run_dir)


def _written(result: MultiMapResult, run_dir: str | Path) -> MultiMapResult:
    write_json(
        Path(run_dir) / RESULT, {**result.to_dict(), "consistent": result.consistent.tolist()}
    )
    return result


def held_out_queries(stacks: PreprocessResult, query: str | None = None) -> QuerySet:
    """The query set ``query`` of the stacks (the map session's name means its held-out
    part); by default the map session's held-out traversal, which no classifier trained on."""
    from diagnosis.localizer.localization import query_sets
    from toolkit.learn.splits import SplitConfig

    sets = query_sets(stacks, SplitConfig())
    picked = [q for q in sets if query is None or q.name in (query, f"{query} held-out")]
    if not picked:
        raise ConfigError(f"no query set {query!r} in {stacks.out} ({[q.name for q in sets]})")
    return picked[0]


def flag_relative(
    table: np.ndarray,
    places: np.ndarray,
    counts: np.ndarray,
    names: Sequence[str],
    config: MultiMapConfig,
) -> list[tuple[int, str]]:
    """The (place, map) pairs of an evidence table ``[P, N]`` above ``flag_threshold`` times
    its largest pair (evidence has no fixed scale, unlike an inconsistency rate), at places
    with at least ``min_queries`` queries (``counts [P]``)."""
    top = table.max() if table.size else 0.0
    return [
        (int(places[k]), names[j])
        for k in range(len(places))
        for j in range(len(names))
        if counts[k] >= config.min_queries and top > 0 and table[k, j] > config.flag_threshold * top
    ]


def _sessions(stacks: PreprocessResult, sessions: Sequence[str] | None) -> list[str]:
    names = list(sessions) if sessions else list(stacks.stacks)
    unknown = sorted(set(names) - set(stacks.stacks))
    if unknown:
        raise ConfigError(f"no session(s) {unknown} in {stacks.out} ({list(stacks.stacks)})")
    return names


def multimap_run(
    stacks: str | Path | PreprocessResult,
    classifier: str | Path,
    out: str | Path,
    *,
    sessions: Sequence[str] | None = None,
    query: str | None = None,
    finetune_epochs: int = 2,
    config: MultiMapConfig | None = None,
    by: By = "localization",
    evidence: EvidenceConfig | None = None,
    overwrite: Overwrite = False,
    device: str = "auto",
    progress: bool = True,
) -> MultiMapResult:
    """``mapdiag multimap``: :func:`diagnose_maps` into the run folder ``out`` (module
    docstring), which holds the fine-tuned classifiers and ``multimap.json``.

    A folder holding a multimap of other sessions, query, settings or base classifier is
    refused unless ``overwrite`` (which replaces it); one of the same key is read back, and
    recomputed when the stacks' content changed since.
    """
    config = config or MultiMapConfig()
    stacks = stacks if isinstance(stacks, PreprocessResult) else open_stacks(stacks)
    names = _sessions(stacks, sessions)
    key = {
        "config": to_dict(config),
        "sessions": names,
        "query": query,
        "finetune_epochs": finetune_epochs,
        "classifier": str(Path(classifier).resolve()),
        "classifier_sha256": file_digest(classifier),
        "stacks": str(stacks.out.resolve()),
    }
    if by != "localization":  # the seed's answers keep the key they always had
        key["by"] = by
        key["evidence"] = to_dict(evidence or EvidenceConfig()) if by == "evidence" else None
    inputs = {
        "stacks": content_id(stacks.out, PREPROCESS_KIND),
        "sessions": {name: stacks.stacks[name].content for name in names},
    }
    out = Path(out)
    reads = [stacks.out, Path(classifier)]
    with open_run(
        out, MULTIMAP_KIND, key, inputs=inputs, overwrite=overwrite, reads=reads
    ) as run:  # fmt: skip
        if run.done:
            return MultiMapResult.from_dict(read_json(out / RESULT))
        run.begin()
        result = diagnose_maps(
            stacks, classifier, out, sessions=names, query=query,
            finetune_epochs=finetune_epochs, config=config, by=by, evidence=evidence,
            device=device, progress=progress,
        )  # fmt: skip
        run.commit(files=[RESULT])
    return result


# ----------------------------------------------------------------------------- against truth
def change_amounts(
    world_truth: WorldTruth,
    places: PlaceTable,
    place_ids: np.ndarray,
    maps: Sequence[str],
    query_season: str,
    band_m: tuple[float, float] = (0.5, 1.5),
    unchanged_kinds: tuple[str, ...] = (),
) -> np.ndarray:
    """float ``[P, N]``: per place and map, the footprint [m^2] of the objects that differ
    between that map's season and the queries' season and reach into the height band the
    images keep (the change the map's localizer could be failing on), summed over the parts
    whose centre lies in the place's cell; objects of ``unchanged_kinds`` left out (a
    diagnostic, as :class:`toolkit.truth.groundtruth.GroundTruthConfig` has it)."""
    out = np.zeros((len(place_ids), len(maps)))
    row_of = {int(p): k for k, p in enumerate(place_ids)}
    for j, season in enumerate(maps):
        for obj in world_truth.changed_ids(season, query_season):
            record = world_truth.objects[int(obj)]
            if record.kind in unchanged_kinds:
                continue
            parts = record.parts
            parts = parts[(parts["z1"] >= band_m[0]) & (parts["z0"] <= band_m[1])]
            if not len(parts):
                continue
            area = np.where(parts["b"] > 0, parts["a"] * parts["b"], np.pi * parts["a"] ** 2)
            where = places.labels(np.stack([parts["x"], parts["y"]], axis=1))
            for place, a in zip(where, area):
                if int(place) in row_of:
                    out[row_of[int(place)], j] += float(a)
    return out


def score_against_truth(result: MultiMapResult, amounts: np.ndarray) -> dict[str, Any]:
    """How well the place x map inconsistency finds where each map changed.

    Over the (place, map) pairs of the maps other than the queries' own season (whose
    localizer has nothing to fail on), a pair is *changed* when its change amount
    (:func:`change_amounts`) is in the upper half of those pairs' amounts; the AP of the
    inconsistency against that label stands beside its positive rate (random's AP), with the
    Spearman correlation of inconsistency and amount.
    """
    from scipy.stats import spearmanr

    query = result.query_session
    others = [j for j, m in enumerate(result.maps) if m != query]
    score = result.inconsistency[:, others].ravel()
    amount = amounts[:, others].ravel()
    if not len(amount):
        return {"ap": float("nan"), "positive_rate": float("nan"), "pairs": 0}
    labels = amount > np.median(amount)
    rho = spearmanr(score, amount)[0] if np.ptp(score) > 0 and np.ptp(amount) > 0 else np.nan
    return {
        "ap": average_precision(score, labels) if labels.any() else float("nan"),
        "positive_rate": float(labels.mean()),
        "spearman": float(rho),
        "pairs": len(amount),
        "median_amount_m2": float(np.median(amount)),
        "flagged_precision": _flag_precision(result, amounts, labels, others),
    }


def _flag_precision(
    result: MultiMapResult, amounts: np.ndarray, labels: np.ndarray, others: list[int]
) -> float:
    """Share of the flagged (place, map) pairs (other maps) that are labelled changed."""
    row = {int(p): k for k, p in enumerate(result.places)}
    grid = labels.reshape(len(result.places), len(others))
    col = {j: i for i, j in enumerate(others)}
    hits = [
        bool(grid[row[p], col[result.maps.index(m)]])
        for p, m in result.flagged
        if result.maps.index(m) in col
    ]
    return float(np.mean(hits)) if hits else float("nan")
