"""Classifier vs retrieval on the same live images.

Both localizers diagnose the same live images of one (map, live) season pair with the same
detector (:func:`diagnosis.score.experiments.diagnose_pair`). Their scores stand side by side, and
the per-image rank correlation of their two change maps says whether they point at the same
places: similar APs with a low correlation mean they fail on different windows.

:func:`comparison_table` is what the demo reports per pair; :func:`compare_localizers` is the
same from files, for ``mapdiag compare`` and the notebooks. Its ``out`` is a run folder
(:func:`toolkit.core.runfolder.open_run`, kind ``comparison``: locked, keyed by the live session,
both checkpoints' content, the database, the detector and the truth; committed last), so a
comparison of another configuration in the same folder is refused unless ``overwrite``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from diagnosis.change.detect import DetectConfig
from diagnosis.localizer.maps import index_for_session, load_localizer
from diagnosis.score.experiments import PairResult, diagnose_pair
from retrieval.index import INDEX_KIND
from toolkit.core.config import to_dict
from toolkit.core.errors import ConfigError
from toolkit.core.io import write_json
from toolkit.core.runfolder import Overwrite, content_id, file_digest, open_run
from toolkit.image.preprocess import PREPROCESS_KIND, PreprocessResult, open_stacks

LOCALIZERS = ("classifier", "retrieval")
#: Detectors that ask no localizer, compared on the same live images (``compare --peer``).
PEERS = ("dufomap",)
#: The run-folder kind of ``mapdiag compare``'s output.
COMPARISON_KIND = "comparison"


def _ranks(x: np.ndarray) -> np.ndarray:
    order = np.argsort(x, kind="stable")
    r = np.empty(len(x))
    r[order] = np.arange(len(x))
    return r


def map_rank_correlation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per image, the rank correlation of two change maps: float64 ``[B]`` from two
    ``[B, H, W]`` stacks; NaN where either map is constant (it ranks nothing)."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        raise ValueError(f"change maps of different shapes: {a.shape} vs {b.shape}")
    return np.array(
        [
            float(np.corrcoef(_ranks(x.ravel()), _ranks(y.ravel()))[0, 1])
            if x.std() > 0 and y.std() > 0
            else float("nan")
            for x, y in zip(a, b)
        ]
    )


def comparison_table(pair: PairResult, truth: str = "exact") -> dict[str, Any]:
    """Both localizers' top-1, cell mAP and region AP (each with its positive rate) on
    ``truth``, and the mean rank correlation of their maps over the pair's images."""
    missing = [name for name in LOCALIZERS if name not in pair.detections]
    if missing or truth not in pair.truths:
        raise ConfigError(
            f"{pair.name}: a comparison needs both localizers' detections and the {truth} "
            f"truth (missing: {missing + ([truth] if truth not in pair.truths else [])})"
        )
    table: dict[str, Any] = {}
    for name in [*LOCALIZERS, *(n for n in pair.detections if n not in LOCALIZERS)]:
        s = pair.scores[name][truth]
        table[name] = {
            "top1": s["localizer_top1"],  # None for a peer (it asks no localizer)
            "cell_map": s["cell"]["map"],
            "region_ap": s["region"]["ap"],
            "cell_positive_rate": s["cell"]["positive_rate"],
            "region_positive_rate": s["region"]["positive_rate"],
        }
    corr = map_rank_correlation(
        pair.detections["classifier"].maps, pair.detections["retrieval"].maps
    )
    table["map_rank_correlation"] = float(np.nanmean(corr)) if np.isfinite(corr).any() else None
    return table


@dataclass
class Comparison:
    """One pair's comparison: the table of :func:`comparison_table` and what it was made of."""

    pair: PairResult
    truth: str
    table: dict[str, Any]

    def render(self) -> str:
        lines = [
            f"{self.pair.map_session} -> {self.pair.live_session}: classifier vs retrieval on "
            f"{len(self.pair.image_ids)} live images ({self.truth} truth)",
            f"{'localizer':<12}{'top-1':>7}{'cell mAP':>10}{'random':>8}{'region AP':>11}"
            f"{'random':>8}",
        ]
        for name in [n for n in self.table if isinstance(self.table[n], dict)]:
            r = self.table[name]
            top1 = "-" if r["top1"] is None else f"{r['top1']:.3f}"
            lines.append(
                f"{name:<12}{top1:>7}{r['cell_map']:>10.3f}{r['cell_positive_rate']:>8.3f}"
                f"{r['region_ap']:>11.3f}{r['region_positive_rate']:>8.3f}"
            )
        corr = self.table["map_rank_correlation"]
        lines.append(
            "rank correlation of the two change maps (mean over images): "
            + ("n/a" if corr is None else f"{corr:.3f}")
        )
        return "\n".join(lines)


def compare_localizers(
    stacks: str | Path | PreprocessResult,
    live_session: str,
    out: str | Path,
    *,
    classifier: str | Path,
    descriptor: str | Path,
    index: str | Path | None = None,
    detect_config: DetectConfig | None = None,
    truth: str = "exact",
    peers: Sequence[str] = (),
    overwrite: Overwrite = False,
    device: str = "auto",
    progress: bool = True,
) -> Comparison:
    """Detect changes in ``live_session`` with both localizers, score both, compare.

    Args:
        stacks: a ``mapdiag preprocess`` folder (or its result).
        live_session: the session to diagnose.
        out: run folder for the detections, truths, scores and ``comparison.json`` (module
            docstring): one holding a comparison of another configuration is refused unless
            ``overwrite``.
        classifier: the map session's classifier checkpoint (its header names the map).
        descriptor: the descriptor checkpoint.
        index: the map session's database; default: built into ``out/index`` from the map
            session's stack, which ``stacks`` must then hold.
        truth: ``exact`` (simulated worlds) or ``data`` (registration-based).
        peers: detectors that ask no localizer, scored on the same live images beside them:
            ``dufomap`` (:mod:`diagnosis.change.dufomap`, ``detect_config.dufomap``).
    """
    out = Path(out)
    stacks = stacks if isinstance(stacks, PreprocessResult) else open_stacks(stacks)
    if live_session not in stacks.stacks:
        raise ConfigError(
            f"no live session {live_session!r} in {stacks.out} ({list(stacks.stacks)})"
        )
    clf, map_session = load_localizer("classifier", classifier, device=device)
    map_session = map_session or stacks.map_session
    if index is None and map_session not in stacks.stacks:
        raise ConfigError(
            f"{stacks.out}: no stack of the map session {map_session!r} (the classifier "
            f"{classifier} is of it; the stacks hold {', '.join(stacks.stacks)}), so its "
            "database cannot be built: pass --index (the map's `mapdiag index` folder), or "
            f"preprocess {map_session} with the other sessions"
        )
    detect_config = detect_config or DetectConfig()
    key: dict[str, Any] = {
        "live_session": live_session,
        "map_session": map_session,
        "classifier_sha256": file_digest(classifier),
        "descriptor_sha256": file_digest(descriptor),
        "index": str(Path(index).resolve()) if index is not None else None,
        "detect": to_dict(detect_config),
        "truth": truth,
        "stacks": str(stacks.out.resolve()),
    }
    unknown = sorted(set(peers) - set(PEERS))
    if unknown:
        raise ConfigError(f"unknown peer(s) {unknown}: the peers are {', '.join(PEERS)}")
    if peers:
        key["peers"] = list(peers)
    inputs = {
        "stacks": content_id(stacks.out, PREPROCESS_KIND),
        "index": content_id(index, INDEX_KIND) if index is not None else None,
    }
    reads = [stacks.out, Path(classifier), Path(descriptor)]
    reads += [Path(index)] if index is not None else []
    with open_run(
        out, COMPARISON_KIND, key, inputs=inputs, overwrite=overwrite, reads=reads
    ) as run:  # fmt: skip
        # Recomputed even when done: the pair's detections and truths are reused from
        # their own (keyed) folders inside ``out``, and the pair is what is shown.
        run.begin()
        if index is None:
            index = index_for_session(
                stacks, descriptor, map_session, out / "index", device=device, progress=progress
            )
        ret, _ = load_localizer(
            "retrieval", descriptor, index=index, places_csv=stacks.out / "places.csv",
            device=device,
        )  # fmt: skip
        pair = diagnose_pair(
            stacks,
            {"classifier": clf, "retrieval": ret},
            map_session,
            live_session,
            out,
            detect_config=detect_config,
            truth_kinds=(truth,),
            progress=progress,
        )
        for peer in peers:
            _add_peer(pair, stacks, out / peer, detect_config, truth, progress)
        result = Comparison(pair, truth, comparison_table(pair, truth))
        write_json(out / "comparison.json", {"pair": pair.name, "truth": truth, **result.table})
        run.commit(files=["comparison.json"])
    return result


def _add_peer(
    pair: PairResult,
    stacks: PreprocessResult,
    out: Path,
    config: DetectConfig,
    truth: str,
    progress: bool,
) -> None:
    """DUFOMap's detection of the pair's live images (kept in ``out``) and its scores."""
    from diagnosis.change.dufomap_detect import detect_dufomap
    from diagnosis.score.scoring import score_detection

    det = detect_dufomap(
        stacks, pair.live_session, pair.map_session, out, config=config.dufomap,
        live=config.live, wfm=config.wfm, indices=pair.image_ids, overwrite="stale",
        progress=progress,
    )  # fmt: skip
    pair.detections["dufomap"] = det
    pair.scores["dufomap"] = {truth: score_detection(det, pair.truths[truth])}
