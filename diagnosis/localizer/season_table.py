"""Recall@1 at 5 m of every localizer per query set, query by query, with intervals, and the
yaw sweep (issue 17): the table the descriptor's bars are judged on.

``season_table(stacks, checkpoint, yaws_deg=[0, 45, ...])`` answers, for the learned
descriptor, raw BEV and Scan Context, each query set of :func:`query_sets` (the map season's
held-out traversal, then each other season) with every query turned about the sensor by each
yaw (:mod:`retrieval.season_recall`): per method the hits of the counted queries and the
recall with its paired-bootstrap 95% interval. The protocol is the demo's localization table's
(:func:`diagnosis.localizer.localization.evaluate_localization`): the database is the map
season's training images (its index), every ``every``-th query image, the held-out
traversal excludes nothing (it is another drive).

    .venv/bin/python benchmarks/bench_descriptor.py --stacks S --checkpoint C --yaws 0 90 180
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from diagnosis.localizer.localization import _raw_neighbours, query_sets
from diagnosis.localizer.maps import index_for_session
from retrieval.baselines import ScanContextDatabase, build_raw_bev_index, rank_all
from retrieval.evaluate import default_exclusion
from retrieval.localizer import RetrievalLocalizer
from retrieval.season_recall import (
    recall_interval,
    top1_hits,
    yawed_image_ranker,
    yawed_scan_context_ranker,
)
from toolkit.core.config import from_dict
from toolkit.core.io import write_json
from toolkit.datasets import open_session
from toolkit.image.preprocess import open_stacks
from toolkit.learn.splits import SplitConfig


def default_index_dir(checkpoint: str | Path, session: str) -> Path:
    """``<run>/index/<session>`` for a run's ``best`` checkpoint, ``<run>/index/<stem>/<session>``
    for any other (two checkpoints of one run evaluated at once raced on one folder, each
    replacing the other's index)."""
    path = Path(checkpoint)
    index = path.parent / "index"
    return index / session if path.stem == "best" else index / path.stem / session


def season_table(
    stacks_dir: str | Path,
    checkpoint: str | Path,
    *,
    yaws_deg: list[float],
    every: int = 4,
    baselines: bool = True,
    json_path: str | None = None,
    radius_m: float = 5.0,
    index_dir: str | Path | None = None,
    baseline_cache: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """``table[yaw][query set][method]``: ``hits`` (bool list over the counted queries) and
    ``recall`` (% with its 95% interval, :meth:`Interval.to_dict`).

    Args:
        stacks_dir: a ``mapdiag preprocess`` folder.
        checkpoint: the descriptor; its index is built in ``index_dir`` (default: beside it,
            :func:`default_index_dir`).
        yaws_deg: query yaws [deg] (the sensor's turn, left positive).
        baselines: also raw BEV and Scan Context; ``baseline_cache`` (a dict, filled here)
            keeps their hits between calls on the same stacks.
        json_path: also write the table there.
    """
    stacks = open_stacks(stacks_dir)
    ms = stacks.map_session
    index_dir = Path(index_dir or default_index_dir(checkpoint, ms))
    index_for_session(stacks, checkpoint, ms, index_dir, device="cpu", progress=False)
    loc = RetrievalLocalizer.from_files(checkpoint, index_dir, stacks.out / "places.csv", "cpu")
    db, map_stack = loc.index, stacks.stacks[ms]
    db_items = np.asarray(db.image_index)
    split = from_dict(SplitConfig, db.header.get("split", {}))
    data, fmt = stacks.source
    cache = baseline_cache if baseline_cache is not None else {}
    sc = None
    if baselines:
        raw = build_raw_bev_index(map_stack, db_items)
        raw_nb = _raw_neighbours(raw)
        if not all(f"{y}/{q.name}" in cache for y in yaws_deg for q in query_sets(stacks, split)):
            sc = ScanContextDatabase.from_stack(open_session(fmt, data, ms), map_stack, db_items)
    table: dict[str, Any] = {}
    for yaw in yaws_deg:
        rad = float(np.deg2rad(yaw))
        for qs in query_sets(stacks, split, every):
            ex = default_exclusion(
                qs.stack.session, qs.stack.traversals[qs.indices], list(db.item_sessions),
                db.traversals,
            )  # fmt: skip
            rankers = {"descriptor": yawed_image_ranker(loc.neighbours, qs.stack, 30, rad)}
            key = f"{yaw}/{qs.name}"
            if baselines and key not in cache:
                assert sc is not None  # built above whenever a key is missing
                session = open_session(fmt, data, qs.stack.session)
                rankers["raw BEV"] = yawed_image_ranker(raw_nb, qs.stack, 30, rad)
                rankers["Scan Context"] = yawed_scan_context_ranker(sc, session, qs.stack, 30, rad)
            row: dict[str, Any] = {}
            for name, ranker in rankers.items():
                hit, counted = top1_hits(
                    qs.stack.xy[qs.indices], rank_all(ranker, qs.indices), db.xy, radius_m, ex
                )
                row[name] = hit[counted].tolist()
            if baselines:
                cache.setdefault(key, {k: v for k, v in row.items() if k != "descriptor"})
                row.update(cache[key])
            table.setdefault(f"{yaw:g}", {})[qs.name] = {
                name: {"hits": hits, "recall": recall_interval(np.array(hits)).to_dict()}
                for name, hits in row.items()
            }
    if json_path:
        write_json(Path(json_path), table)
    return table


def render_table(table: dict[str, Any]) -> str:
    """One line per yaw and query set: recall@1 (%) [95% interval] of each method, then the
    descriptor minus each other method on the same queries (points, paired 95% interval: the
    figure issue 17's bars compare). The caller prints it: library code does not talk to the
    terminal."""
    lines = []
    for yaw, sets in table.items():
        for name, methods in sets.items():
            cells = "  ".join(
                f"{m} {r['recall']['value']:.1f} [{r['recall']['low']:.1f}, "
                f"{r['recall']['high']:.1f}] (n={len(r['hits'])})"
                for m, r in methods.items()
            )
            lines.append(f"yaw {yaw:>4} deg  {name:<22} {cells}")
            gains = paired_gains(methods)
            if gains:
                shown = "  ".join(
                    f"descriptor - {m} {g['value']:+.1f} [{g['low']:+.1f}, {g['high']:+.1f}]"
                    for m, g in gains.items()
                )  # fmt: skip
                lines.append(f"{'':>14}{'':<23}{shown}")
    return "\n".join(lines)


def paired_gains(methods: dict[str, Any]) -> dict[str, dict[str, float]]:
    """The descriptor's R@1 minus each other method's on the same queries, in points, with
    its paired-bootstrap 95% interval (:func:`toolkit.score.bootstrap.mean_difference`)."""
    from toolkit.score.bootstrap import mean_difference

    if "descriptor" not in methods:
        return {}
    mine = 100.0 * np.asarray(methods["descriptor"]["hits"], dtype=float)
    return {
        m: mean_difference(mine, 100.0 * np.asarray(r["hits"], dtype=float)).to_dict()
        for m, r in methods.items()
        if m != "descriptor" and len(r["hits"]) == len(mine) and len(mine)
    }
