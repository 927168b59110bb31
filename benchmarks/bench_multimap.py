"""Multi-map mutual diagnosis on each place's own ground, beside trivial baselines (issue 19).

Per world seed: the map season's held-out traversal queries every season's map; each map's
evidence comes through that map's own classifier (fine-tuned as the demo does) against its own
twins, restricted to each place's ground (:mod:`diagnosis.change.multimap_ground`, reduce
``union``). A (place, map) pair is changed when the map's change amount there (the exact
truth's footprint, :func:`diagnosis.change.multimap.change_amounts`) is in the upper half of
the pairs' (the maps other than the query's own season); its AP stands beside random (the
positive rate; the bar is 1.5x) and beside the best trivial baseline, each ratio with a
bootstrap 95% interval over places (a place's pairs are drawn together).

The learned variants (``learned-joint...``, :data:`bench_change_detection.LEARNED`) read one
change network trained on the query season's map traversals (the held-out traversal, the
queries, is never trained on; cached in ``work/nets`` as ``bench_change_detection.py`` caches
it), through every map's twins: it compares a live image with map views, whatever their season.

Trivial baselines, per pair: ``queries`` (the place's query count, the same for every map) and
``occupied`` (the area of the place's ground that the queries or the map's twins show occupied:
what there is to change).

Reuses ``bench_change_detection.py``'s work folders (world, stacks, classifier):

    python benchmarks/bench_multimap.py --seeds 0 2
    python benchmarks/bench_multimap.py --seeds 2 --work-root /tmp --variants default live4
    python benchmarks/bench_multimap.py --seeds 3 --variants learned-joint learned-joint-alone
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

import numpy as np
from bench_change_detection import ADDED_WEIGHT, learned_model, learned_net, prepare

from diagnosis.change.multimap import change_amounts
from diagnosis.change.multimap_ground import GroundMaps, ground_maps
from diagnosis.change.wfm import wfm_preset
from diagnosis.evidence.registry import EvidenceConfig
from diagnosis.localizer.classifier import ClassifierLocalizer
from diagnosis.localizer.maps import classifier_for_session
from toolkit.core.io import write_json
from toolkit.score.ap import average_precision
from toolkit.score.bootstrap import format_interval, pooled_ap_ratio, ratio_of_means
from toolkit.sim import load_truth

#: evidence variant -> its kind (``None``: the raw twin pixel difference, no localizer)
VARIANTS: dict[str, EvidenceConfig | None] = {
    "pixels": None,
    "features-alone": EvidenceConfig(seen_through=0.0),
    "default": EvidenceConfig(),
    "added": EvidenceConfig(seen_added=ADDED_WEIGHT),
    "live4": EvidenceConfig(live_views=4),
    "added-live4": wfm_preset("full-visibility").evidence,
}
#: learned evidence variants (their network trained per work folder, :func:`learned_evidence`)
LEARNED_VARIANTS = ("learned-joint", "learned-joint-alone", "learned-joint-live4")


def learned_evidence(work: Path, stacks: Any, variant: str) -> EvidenceConfig:
    """The learned ``variant``'s evidence, its network trained on the map session's stack (the
    same cached weights as ``bench_change_detection.py``'s)."""
    trained, settings = learned_net(variant)
    model = learned_model(work, trained, stacks.stacks[stacks.map_session])
    return EvidenceConfig(kind="learned", model=str(model), **settings)


def baselines(maps: GroundMaps) -> dict[str, np.ndarray]:
    """Trivial per-pair scores ``[P, N]`` on the same places and maps as the evidence's."""
    occupied = {m: (o.astype(np.float32), o) for m, (_, o) in maps.evidence.items()}
    area = maps.table(evidence=occupied).inconsistency
    _, counts = np.unique(maps.targets, return_counts=True)
    return {"queries": np.repeat(counts[:, None].astype(float), area.shape[1], 1), "occupied": area}


def score(
    table: np.ndarray, amount: np.ndarray, reference: dict[str, np.ndarray], resamples: int
) -> dict[str, Any]:
    """AP of ``table`` ``[P, N']`` against the upper half of the pairs' change ``amount``,
    over random and over the best of the ``reference`` baselines (chosen on all places),
    with intervals over places."""
    labels = amount > np.median(amount)
    ap = average_precision(table.ravel(), labels.ravel())
    aps = {k: average_precision(v.ravel(), labels.ravel()) for k, v in reference.items()}
    best = max(aps, key=aps.__getitem__)
    return {
        "ap": ap,
        "positive_rate": float(labels.mean()),
        "x_random": pooled_ap_ratio(table, labels, resamples=resamples).to_dict(),
        "best_baseline": best,
        "x_baseline": pooled_ap_ratio(
            table, labels, reference[best], resamples=resamples
        ).to_dict(),
        "spearman": _spearman(table.ravel(), amount.ravel()),
        **within_place(table, amount, reference, resamples),
    }


def within_place(
    table: np.ndarray, amount: np.ndarray, reference: dict[str, np.ndarray], resamples: int
) -> dict[str, Any]:
    """Which map changed most at each place (the one to re-survey there): the share of places
    (with one map changed most) where the table's largest pair is it, over chance (1 / maps)
    and over the best baseline's share, with intervals over places."""
    top = amount.max(1, keepdims=True)
    use = (top[:, 0] > 0) & ((amount == top).sum(1) == 1)
    truth = amount[use].argmax(1)

    def hits(t: np.ndarray) -> np.ndarray:
        return (t[use].argmax(1) == truth).astype(float)

    mine = hits(table)
    shares = {k: float(hits(v).mean()) for k, v in reference.items()}
    best = max(shares, key=shares.__getitem__)
    chance = np.full(len(mine), 1.0 / table.shape[1])
    return {
        "within_places": int(use.sum()),
        "within_share": float(mine.mean()),
        "within_x_chance": ratio_of_means(mine, chance, resamples=resamples).to_dict(),
        "within_best_baseline": best,
        "within_x_baseline": ratio_of_means(
            mine, hits(reference[best]), resamples=resamples
        ).to_dict(),
    }


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    from scipy.stats import spearmanr

    return float(spearmanr(a, b)[0]) if np.ptp(a) > 0 and np.ptp(b) > 0 else float("nan")


def run_seed(work: Path, seed: int, variants: list[str], resamples: int) -> dict[str, Any]:
    prep = prepare(work, seed)
    stacks, base = prep["stacks"], prep["classifier"]
    locs = {
        s: ClassifierLocalizer.load(
            classifier_for_session(
                stacks, base, s, base.parent / f"finetuned-{s}",
                epochs=prep["demo"].finetune_epochs, progress=False,
            ),
            "cpu",
        )
        for s in stacks.stacks
    }  # fmt: skip
    out: dict[str, Any] = {"seed": seed}
    for name in variants:
        kind = learned_evidence(work, stacks, name) if name in LEARNED_VARIANTS else VARIANTS[name]
        maps = ground_maps(stacks, {s: (kind, None if kind is None else locs[s]) for s in locs})
        result = maps.table()
        if "baselines" not in out:  # the same places, maps and truth for every variant
            amounts = change_amounts(
                load_truth(work / "data"), stacks.places, result.places, result.maps,
                result.query_session,
            )  # fmt: skip
            others = [j for j, m in enumerate(result.maps) if m != result.query_session]
            amount = amounts[:, others]
            labels = amount > np.median(amount)
            refs = {k: v[:, others] for k, v in baselines(maps).items()}
            out["baselines"] = {
                k: average_precision(v.ravel(), labels.ravel()) for k, v in refs.items()
            }
            out["pairs"], out["places"] = int(labels.size), len(result.places)
        out[name] = score(result.inconsistency[:, others], amount, refs, resamples)
        row = out[name]
        print(
            f"seed {seed} {name:>15}: AP {row['ap']:.3f} (positive rate {row['positive_rate']:.2f})"
            f"  x random {format_interval(row['x_random'])}"
            f"  x {row['best_baseline']} {format_interval(row['x_baseline'])}"
            f"  spearman {row['spearman']:.2f} | most changed map at {row['within_places']}"
            f" places: {row['within_share']:.2f}, x chance {format_interval(row['within_x_chance'])}"
            f"  x {row['within_best_baseline']} {format_interval(row['within_x_baseline'])}",
            flush=True,
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 2])
    ap.add_argument("--work-root", type=Path, default=Path("runs/bench-change-detection"),
                    help="holds one s<seed> work folder per seed (bench_change_detection's)")  # fmt: skip
    ap.add_argument(
        "--variants", nargs="+", choices=[*VARIANTS, *LEARNED_VARIANTS], default=list(VARIANTS)
    )
    ap.add_argument("--resamples", type=int, default=1000)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    results = {}
    for seed in args.seeds:
        work = args.work_root / f"s{seed}"
        results[seed] = run_seed(work, seed, args.variants, args.resamples)
        print(f"seed {seed} baselines: {results[seed]['baselines']}")
        write_json(work / "multimap-ground.json", results[seed])


if __name__ == "__main__":
    main()
