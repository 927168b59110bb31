"""Change-detection study: every evidence variant on every season pair, with intervals.

Reuses a work folder (default ``runs/bench-change-detection/s<seed>``): the world, the
stacks, the trained localizers (the demo's settings), the truths and every localizer answer,
so a rerun only scores. Prints, per (pair, localizer, variant), cell mAP per change side and
region AP, each over random and over the best no-localizer baseline with its paired-bootstrap
95% interval over images (:mod:`diagnosis.score.protocol`), and writes them to ``results.json``.

    python benchmarks/bench_change_detection.py --seed 1            # tune here only
    python benchmarks/bench_change_detection.py --seed 2            # never looked at before
    python benchmarks/bench_change_detection.py --seed 2 --variants twin-features --no-dsl \
        --peers default                         # DUFOMap beside the default evidence (issue 18)
    python benchmarks/bench_change_detection.py --seed 2 --variants twin-features --no-dsl \
        --learned learned-joint --no-multimap --unchanged-kinds crown   # the truth without crowns
"""

from __future__ import annotations

import argparse
import functools
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from diagnosis.change.detect import LiveConfig, live_indices
from diagnosis.change.dsl import STRATEGIES, DSLConfig, run_dsl
from diagnosis.change.fusion import FusionConfig, region_means
from diagnosis.change.wfm import WFMConfig, wfm_preset, wfm_windows
from diagnosis.demo import DemoConfig, descriptor_train_config, keyed, multimap_record
from diagnosis.evidence.baselines import baseline_maps
from diagnosis.evidence.engine import QueryResults
from diagnosis.evidence.learn_change import CHANGE_NET_PRESETS, ChangeNetConfig, train_change_net
from diagnosis.evidence.registry import (
    EvidenceConfig,
    EvidenceInputs,
    ask,
    gather_evidence,
    reads_live_free,
)
from diagnosis.evidence.twin import stack_twins, twin_difference
from diagnosis.evidence.visibility import live_seen_free
from diagnosis.localizer.classifier import ClassifierConfig, ClassifierLocalizer, build_model
from diagnosis.localizer.maps import classifier_for_session, index_for_session, load_localizer
from diagnosis.localizer.train_classifier import train_classifier
from diagnosis.score.protocol import ProtocolConfig, baselines_for, render_protocol, score_maps
from diagnosis.score.scoring import point_scores, truths_for
from retrieval.train import train_descriptor
from toolkit.core.config import from_dict, replace, to_dict
from toolkit.core.errors import ConfigError
from toolkit.core.io import read_json, write_json
from toolkit.image.masks import check_mode, roi_layout
from toolkit.image.preprocess import preprocess
from toolkit.learn.training import TrainConfig
from toolkit.score.bootstrap import format_interval, ratio_of_means
from toolkit.score.metrics import cell_level
from toolkit.sim import simulate
from toolkit.truth.groundtruth import GroundTruthConfig

log = logging.getLogger("bench_change_detection")

#: map twins made per live image (the most any variant compares)
TWINS = 8

#: weight of the added side of the seen-through evidence in the *-added variants (seed 0
#: WI->SP, cell mAP over the default, classifier: 0.5 1.07, 1 1.10, 2 1.09)
ADDED_WEIGHT = 1.0

#: variants whose point-level figures are computed too (they reopen every live scan)
POINT_VARIANTS = ("paper", "twin-features")

#: variant name -> WFM settings (the queries of equal windows are asked once and replayed).
VARIANTS: dict[str, WFMConfig] = {
    "paper": WFMConfig(
        mode="erase",
        fusion=FusionConfig(evidence="rank", rank_fusion="sum", entropy_policy="bonus"),
        evidence=EvidenceConfig(kind="failure"),
    ),
    "failure": WFMConfig(evidence=EvidenceConfig(kind="failure")),
    "twin-failure": WFMConfig(evidence=EvidenceConfig(kind="twin-failure")),
    "twin-answers": WFMConfig(evidence=EvidenceConfig(kind="twin-answers")),
    "twin-answers-25": WFMConfig(mask_side=25, evidence=EvidenceConfig(kind="twin-answers")),
    "twin-features": WFMConfig(),
    "twin-features-1twin": WFMConfig(evidence=EvidenceConfig(twins=1)),
    "twin-features-3twins": WFMConfig(evidence=EvidenceConfig(twins=3)),
    "twin-features-8twins": WFMConfig(evidence=EvidenceConfig(twins=8)),
    "twin-features-l1": WFMConfig(evidence=EvidenceConfig(level=1)),
    "twin-features-tol0": WFMConfig(evidence=EvidenceConfig(tolerance_m=0.0)),
    "twin-features-all": WFMConfig(evidence=EvidenceConfig(region="all")),
    # the localizer's features alone: without the default's 4 x seen-through removed evidence
    # (issues 18/19; weight and reach chosen on seed 0 WI->SP; diagnosis.evidence.visibility)
    "twin-features-alone": WFMConfig(evidence=EvidenceConfig(seen_through=0.0)),
    # + the added side (the twins' own sensors' free space where the live image is occupied;
    # weight chosen on seed 0 WI->SP among 0.5 / 1 / 2; not the default yet)
    "twin-features-added": WFMConfig(evidence=EvidenceConfig(seen_added=ADDED_WEIGHT)),
    # + what nearby live scans saw free (a removed object hidden from one scan; issue 19)
    "twin-features-live4": WFMConfig(evidence=EvidenceConfig(live_views=4)),
    "twin-features-added-live4": wfm_preset("full-visibility"),  # both opt-in sides at once
}

#: variants the DUFOMap peer rows are paired with besides the default evidence
PEER_VARIANTS = ("twin-features", "twin-features-alone", "twin-features-added",
                 "twin-features-live4", "twin-features-added-live4")  # fmt: skip


def prepare(
    work: Path, seed: int, size: str = "small", pairs: tuple[str, ...] = ()
) -> dict[str, Any]:
    """World, stacks and per-pair localizers with the demo's settings (cached in ``work``);
    ``pairs`` (MAP:LIVE) picks some of the demo's pairs (default: all)."""
    demo = DemoConfig(seed=seed, size=size, device="cpu")
    demo = replace(demo, pairs=pairs) if pairs else demo
    data = work / "data"
    simulate(data, size, seed, progress=False)
    stacks = preprocess(data, progress=False)
    train = TrainConfig(epochs=demo.classifier_epochs, seed=seed, device="cpu")
    base = ClassifierConfig()
    clf_cfg = replace(base, train=train, split=replace(base.split, train_every=demo.train_every))
    runs = work / "runs"
    clf = train_classifier(stacks, keyed(runs, "classifier", clf_cfg), clf_cfg, resume=True)
    desc_cfg = descriptor_train_config(demo)  # the demo's recipe (issue 17), on the CPU
    desc = train_descriptor(stacks, keyed(runs, "descriptor", desc_cfg), desc_cfg, resume=True)
    localizers = {}
    for spec in demo.pairs:
        map_session, _, live = spec.partition(":")
        clf_path = classifier_for_session(
            stacks, clf.best_path, map_session,
            clf.best_path.parent / f"finetuned-{map_session}", epochs=demo.finetune_epochs,
            progress=False,
        )  # fmt: skip
        index = index_for_session(
            stacks, desc.best_path, map_session,
            desc.best_path.parent / "index" / map_session, device="cpu", progress=False,
        )  # fmt: skip
        c, _ = load_localizer("classifier", clf_path, device="cpu")
        r, _ = load_localizer(
            "retrieval", desc.best_path, index=index, places_csv=stacks.out / "places.csv",
            device="cpu",
        )  # fmt: skip
        localizers[(map_session, live)] = {"classifier": c, "retrieval": r}
    return {"stacks": stacks, "localizers": localizers, "demo": demo, "classifier": clf.best_path}


def cached_answers(path: Path, inputs: EvidenceInputs, side: str) -> QueryResults:
    """The localizer's answers to ``inputs``' windows (live or twin), kept in ``path``."""
    if path.exists():
        with np.load(path) as z:
            if np.array_equal(z["windows"], inputs.windows.numpy()):
                t = {k: torch.from_numpy(z[k]) for k in z.files}
                return QueryResults(
                    t["ranks"], t["entropy"], t["probs"], t["windows"], inputs.mode, t["pdv"]
                )
    q = ask(inputs, side)
    assert q.pdv is not None
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(
        path, ranks=q.ranks.numpy(), entropy=q.entropy.numpy(), probs=q.target_prob.numpy(),
        windows=q.windows.numpy(), pdv=q.pdv.numpy(),
    )  # fmt: skip
    return q


def pair_truths(
    folder: Path, stacks: Any, map_s: str, live_s: str, ids: np.ndarray,
    truth: GroundTruthConfig | None,
) -> list[Any]:  # fmt: skip
    """The pair's exact truths, cached in its folder (a truth with unchanged kinds in a
    folder of its own beside them, so neither overwrites the other)."""
    truth = truth or GroundTruthConfig()
    folder = folder / truth.without if truth.without else folder
    folder.mkdir(parents=True, exist_ok=True)
    return truths_for(stacks, map_s, live_s, ids, "exact", truth, cache=folder, progress=False)


def run_pair(
    work: Path,
    stacks: Any,
    map_s: str,
    live_s: str,
    localizers: dict,
    every: int,
    cfg: ProtocolConfig,
    variants: dict[str, WFMConfig],
    dsl: bool = True,
    learned: tuple[str, ...] = (),
    truth: GroundTruthConfig | None = None,
) -> dict[str, Any]:
    live, mstack = stacks.stacks[live_s], stacks.stacks[map_s]
    ids = live_indices(live, LiveConfig(every=every))
    folder = work / "pairs" / f"{map_s}_{live_s}"
    truths = pair_truths(folder, stacks, map_s, live_s, ids, truth)
    images = torch.from_numpy(live.float_images(ids))
    res = live.bev.resolution_m
    twins = stack_twins(images, live.poses[ids], mstack, TWINS, free=True)  # free: *-added
    # what the live images and their nearby live scans saw free: once per setting, any localizer
    live_free = functools.cache(lambda views, reach_m: live_seen_free(live, ids, views, reach_m))
    base = baselines_for(baseline_maps(images), truths)
    h, w = images.shape[-2:]
    out: dict[str, Any] = {
        "images": len(ids),
        "twin_distance_m": float(np.median(twins.distance_m[:, 0])),
    }
    for name, loc in localizers.items():
        out[name] = {}
        for variant, wfm in variants.items():
            windows = wfm_windows(wfm, ids, h, w)
            mode = check_mode(wfm.mode)
            x = EvidenceInputs(
                loc, images, torch.as_tensor(live.places[ids]), windows, mode, twins.views, res,
                twin_free=twins.free,
            )  # fmt: skip
            if reads_live_free(wfm.evidence):
                x.live_free = live_free(wfm.evidence.live_views, wfm.evidence.seen_reach_m)
            if wfm.evidence.kind != "twin-features":
                key = f"{name}_{wfm.mode}{wfm.mask_side}_{wfm.windows}_{wfm.seed}"
                x.answers = {
                    side: cached_answers(folder / "answers" / f"{key}_{side}.npz", x, side)
                    for side in (("live", "twin") if wfm.evidence.needs_twin else ("live",))
                }
            ev = gather_evidence(x, wfm.evidence, wfm.fusion)
            if variant in PEER_VARIANTS:  # the default evidence (and fused): peers' references
                ref = name if variant == "twin-features" else f"{name} {variant}"
                DEFAULT_MAPS[(map_s, live_s, ref)] = ev.maps.numpy()
            fig = score_maps(
                ev.maps.numpy(), truths, base, values=ev.values.numpy(),
                windows=windows.numpy(), mode=mode, config=cfg,
            )  # fmt: skip
            if variant in POINT_VARIANTS:
                fig["point"] = point_scores(ev.maps.numpy(), ids, truths, stacks, map_s, live_s)
            out[name][variant] = fig
            print(render_protocol(f"{map_s}->{live_s} {name} {variant}", fig), flush=True)
            if fig.get("point"):
                p = fig["point"]
                print(
                    f"  points: changed found {p['changed_found']:.3f}, static flagged "
                    f"{p['static_flagged']:.3f} (flagging {p['flagged_fraction']:.3f})"
                )
        refs: dict[str, np.ndarray] = {}
        views = max([learned_net(v)[1].get("live_views", 0) for v in learned], default=0)
        # one live_views setting among the learned variants; the untrained reference with it too
        free = live_free(views, EvidenceConfig().seen_reach_m) if views else None
        out[name]["references"] = references(
            loc, x, truths, base, windows, cfg, refs, (views, free)
        )
        if "twin-features" in out[name]:  # what the localizer's training adds (issue 17)
            fig = out[name]["twin-features"]
            mine = cell_level(DEFAULT_MAPS[(map_s, live_s, name)], truths, cells="occupied").ap
            ref = cell_level(refs["untrained features"], truths, cells="occupied").ap
            fig["versus"] = {"untrained features": ratio_of_means(
                mine, ref, resamples=cfg.resamples, seed=cfg.seed).to_dict()}  # fmt: skip
            print(f"  {name} twin-features x untrained features "
                  f"{format_interval(fig['versus']['untrained features'])}", flush=True)  # fmt: skip
        if learned:
            windows = wfm_windows(WFMConfig(), ids, h, w)
            x = EvidenceInputs(
                loc, images, torch.as_tensor(live.places[ids]), windows, "keep", twins.views, res,
                twin_free=twins.free, live_free=free,
            )  # fmt: skip
            refs["default"] = DEFAULT_MAPS.get((map_s, live_s, name), np.zeros(0))
            train_on = stacks.stacks[stacks.map_session]
            out[name].update(learned_rows(work, map_s, name, train_on, x, truths, base, cfg,
                                          learned, refs))  # fmt: skip
            for variant in learned:  # the peers' references too (one network for both localizers)
                DEFAULT_MAPS[(map_s, live_s, variant)] = LEARNED_MAPS[(map_s, name, variant)]
        if dsl:
            out[name]["dsl"] = dsl_table(folder, name, loc, images, live.places[ids],
                                         twins.views, res, truths, base, cfg)  # fmt: skip
    return out


#: (map, live, localizer) -> the default evidence's maps of the pair (filled by run_pair)
DEFAULT_MAPS: dict[tuple[str, str, str], np.ndarray] = {}


def dufomap_rows(
    work: Path, stacks: Any, map_s: str, live_s: str, every: int, cfg: ProtocolConfig,
    setting: str, truth: GroundTruthConfig | None = None,
) -> dict[str, Any]:  # fmt: skip
    """The ray-casting peer on the pair's live images (diagnosis.score.peers), beside the
    default evidence of each localizer when run_pair scored it."""
    from diagnosis.change.dufomap import DUFOMAP_PRESETS
    from diagnosis.score.peers import dufomap_pair, render_versus

    ids = live_indices(stacks.stacks[live_s], LiveConfig(every=every))
    folder = work / "pairs" / f"{map_s}_{live_s}"
    truths = pair_truths(folder, stacks, map_s, live_s, ids, truth)
    refs = {n: m for (a, b, n), m in DEFAULT_MAPS.items() if (a, b) == (map_s, live_s)}
    det, fig = dufomap_pair(
        stacks, map_s, live_s, ids, truths, folder / f"dufomap-{setting}",
        config=DUFOMAP_PRESETS[setting], wfm=VARIANTS["twin-features"], references=refs,
        protocol=cfg,
    )  # fmt: skip
    fig["point"] = point_scores(det.maps, ids, truths, stacks, map_s, live_s)
    print(render_protocol(f"{map_s}->{live_s} dufomap {setting}", fig), flush=True)
    print(render_versus(f"dufomap {setting}", fig), flush=True)
    return fig


def references(
    loc: Any, x: EvidenceInputs, truths: list, base: Any, windows: torch.Tensor,
    cfg: ProtocolConfig, keep: dict[str, np.ndarray] | None = None,
    live: tuple[int, torch.Tensor | None] = (0, None),
) -> dict[str, Any]:  # fmt: skip
    """What the localizer's training adds: the twins compared as raw pixels (no localizer), and
    through an untrained network of the classifier's architecture (random weights, seed 0),
    both over the default evidence's map views; with ``live`` (``live_views``, the free space
    of :func:`live_seen_free`) the untrained network with it too."""
    assert x.twins is not None
    k = EvidenceConfig().twins  # the same map views as the default evidence
    raw = torch.stack([twin_difference(x.images, x.twins[:, j]) for j in range(k)]).amin(0)
    torch.manual_seed(0)
    net = build_model(ClassifierConfig(), x.images.shape[1], len(loc.places))
    c, h, w = (int(v) for v in x.images.shape[1:])
    untrained = ClassifierLocalizer(net, loc.place_table, (c, h, w))
    wfm = WFMConfig()
    y = EvidenceInputs(
        untrained, x.images, x.targets, windows, "keep", x.twins, x.resolution_m,
        twin_free=x.twin_free,
    )  # fmt: skip
    ev = gather_evidence(y, wfm.evidence, wfm.fusion)
    rows = [("twin pixels", raw, region_means(raw, windows, "keep")),
            ("untrained features", ev.maps, ev.values)]  # fmt: skip
    if live[0]:
        y.live_free = live[1]
        wide = gather_evidence(y, replace(wfm.evidence, live_views=live[0]), wfm.fusion)
        rows.append(("untrained features + live views", wide.maps, wide.values))
    out = {}
    for name, maps, values in rows:
        out[name] = score_maps(
            maps.numpy(), truths, base, values=values.numpy(), windows=windows.numpy(), config=cfg
        )
        print(render_protocol(f"  reference: {name}", out[name]), flush=True)
        if keep is not None:
            keep[name] = maps.numpy()
    return out


#: learned evidence (issue 19): variant -> the change network's settings (ablations: no
#: cross-traversal pull, no pasted-change push, no seasonal nuisance, a head on the
#: localizer's features); one network on the world's map season (its 5 traversals) serves
#: every pair (a head: one per localizer and pair)
LEARNED: dict[str, dict[str, Any]] = {
    "learned": {},
    "learned-self-pairs": {"pairs": "self"},
    "learned-no-push": {"push": False},
    "learned-no-nuisance": {"nuisance": False},
    "learned-head": {"backbone": "head"},
    # one network reads the live image with its map views and their free space (issue 19)
    "learned-joint": CHANGE_NET_PRESETS["joint"],
    "learned-joint-1view": {**CHANGE_NET_PRESETS["joint"], "views": 1},
    "learned-joint-blind": {**CHANGE_NET_PRESETS["joint"], "visibility": False},
    # a new crown instance each season is change in the truth, and the foliage nuisance
    # (thinned or grown discs of vegetation) teaches the network to ignore just that
    "learned-joint-no-foliage": {**CHANGE_NET_PRESETS["joint"], "season": {"patches": 0}},
    # the training seed alone (the noise floor of the ablations above)
    "learned-joint-seed1": {**CHANGE_NET_PRESETS["joint"], "seed": 1},
    "learned-joint-seed2": {**CHANGE_NET_PRESETS["joint"], "seed": 2},
}

#: learned evidence without the seen-through evidence (its default since issues 18/19): variant -> (the
#: LEARNED network it reads, its EvidenceConfig settings); no network of its own
LEARNED_FUSED: dict[str, tuple[str, dict[str, Any]]] = {
    "learned-alone": ("learned", {"seen_through": 0.0}),
    "learned-added": ("learned", {"seen_added": ADDED_WEIGHT}),  # + the added side
    "learned-joint-alone": ("learned-joint", {"seen_through": 0.0}),
    "learned-joint-live4": ("learned-joint", {"live_views": 4}),  # + nearby live scans' free
}


#: (map, localizer, learned variant) -> its maps of the pair (filled by learned_rows)
LEARNED_MAPS: dict[tuple[str, str, str], np.ndarray] = {}


def learned_net(variant: str) -> tuple[str, dict[str, Any]]:
    """The LEARNED network variant a learned row reads, and its evidence settings."""
    return LEARNED_FUSED.get(variant, (variant, {}))


def learned_model(
    work: Path, trained: str, stack: Any, localizer: Any = None, pair: str = ""
) -> Path:
    """The LEARNED network ``trained`` on ``stack``'s weights file, cached in
    ``work/nets/<trained>/<session>/any`` (a head on the localizer's features: one per
    localizer and ``pair``, in ``.../<pair>``)."""
    net = from_dict(ChangeNetConfig, LEARNED[trained])
    head = net.backbone == "head"
    folder = work / "nets" / trained / stack.session / (pair if head else "any")
    return train_change_net(stack, net, folder, localizer=localizer if head else None)


def learned_rows(
    work: Path, map_s: str, name: str, mstack: Any, x: EvidenceInputs, truths: list,
    base: Any, cfg: ProtocolConfig, variants: tuple[str, ...], refs: dict[str, np.ndarray],
) -> dict[str, Any]:  # fmt: skip
    """Each learned variant trained on ``mstack`` (the world's map season, 5 traversals, for
    every pair: no query season is ever trained on; cached in ``work/nets``), scored by the
    protocol, with its cell mAP over the references' (untrained network, default evidence)
    as a ratio with its paired interval."""
    out: dict[str, Any] = {}
    for variant in variants:
        trained, settings = learned_net(variant)
        start = time.perf_counter()
        model = learned_model(work, trained, mstack, x.localizer, f"{name}-{map_s}")
        took = time.perf_counter() - start
        evidence = EvidenceConfig(kind="learned", model=str(model), **settings)
        ev = gather_evidence(x, evidence, FusionConfig())
        maps = LEARNED_MAPS[(map_s, name, variant)] = ev.maps.numpy()
        fig = score_maps(maps, truths, base, values=ev.values.numpy(),
                         windows=x.windows.numpy(), config=cfg)  # fmt: skip
        mine = cell_level(maps, truths, cells="occupied").ap
        fig["versus"] = {
            ref: ratio_of_means(mine, cell_level(m, truths, cells="occupied").ap,
                                resamples=cfg.resamples, seed=cfg.seed).to_dict()
            for ref, m in refs.items() if len(m)
        }  # fmt: skip
        fig["train_s"] = took
        out[variant] = fig
        vs = ", ".join(f"x {r} {format_interval(v)}" for r, v in fig["versus"].items())
        print(render_protocol(f"  {name} {variant} ({took:.0f} s)", fig) + f"\n  {vs}",
              flush=True)  # fmt: skip
    return out


#: relevance feedback is re-measured with these evidence kinds (seed 000's and the new ones)
DSL_EVIDENCE = ("failure", "twin-answers", "twin-features")


def dsl_table(
    folder: Path, name: str, loc: Any, images: torch.Tensor, places: np.ndarray,
    twins: torch.Tensor, res: float, truths: list, base: Any, cfg: ProtocolConfig,
    budget: float = 0.1,
) -> dict[str, Any]:  # fmt: skip
    """DSL (24 RoIs) per evidence kind and strategy at ``budget``: cell figures, calls."""
    n, _, h, w = images.shape
    windows = roi_layout(h, w)[None].expand(n, -1, -1).clone()
    x = EvidenceInputs(loc, images, torch.as_tensor(places), windows, "keep", twins, res)
    answers = {
        side: cached_answers(folder / "answers" / f"{name}_dsl24_{side}.npz", x, side)
        for side in ("live", "twin")
    }
    out: dict[str, Any] = {}
    for kind in DSL_EVIDENCE:
        out[kind] = {}
        for strategy in STRATEGIES:
            dsl = DSLConfig(strategy, budget, evidence=EvidenceConfig(kind=kind))
            r = run_dsl(loc, images, places, dsl, answers=answers, twins=twins, resolution_m=res)
            fig = score_maps(r.maps.numpy(), truths, base, config=cfg)
            out[kind][strategy] = {"cell": fig["cell"], "candidates": r.n_queries,
                                   "localizer_calls": r.localizer_calls}  # fmt: skip
            c = fig["cell"]["all"]
            print(f"  dsl {name} {kind:<14} {strategy:<22} cell mAP {c['map']:.3f} x random "
                  f"{c['x_random']['value']:.2f} x baseline {c['x_baseline']['value']:.2f} "
                  f"({r.n_queries} candidates, {r.localizer_calls} localizer calls)", flush=True)  # fmt: skip
    return out


def summary_table(results: dict[str, Any]) -> str:
    """Markdown: per pair, localizer and variant, the protocol's ratios with their intervals."""
    rows = [
        "| pair | localizer | variant | cell mAP | x random | x baseline | region x random"
        " | region x baseline | added x baseline | removed x baseline | points found / static |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for pair, per in results.items():
        if "->" not in pair:
            continue
        entries = [
            (loc, v, f) for loc in ("classifier", "retrieval") for v, f in per.get(loc, {}).items()
        ]
        entries += [("dufomap", v, f) for v, f in per.get("dufomap", {}).items()]  # the peer
        for loc, variant, f in entries:
            if "cell" not in f:
                continue
            c, r = f["cell"], f["region"]
            pts = f.get("point")
            found = f"{pts['changed_found']:.2f} / {pts['static_flagged']:.2f}" if pts else "-"
            rows.append(
                f"| {pair} | {loc} | {variant} | {c['all']['map']:.3f} "
                f"| {format_interval(c['all']['x_random'])} | {format_interval(c['all']['x_baseline'])} "
                f"| {format_interval(r['x_random'])} | {format_interval(r['x_baseline'])} "
                f"| {format_interval(c['added']['x_baseline'])} | {format_interval(c['removed']['x_baseline'])} | {found} |"
            )
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--size", default="small")
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--every", type=int, default=DemoConfig().live_every, help="live images")
    ap.add_argument("--resamples", type=int, default=1000)
    ap.add_argument("--variants", nargs="+", choices=sorted(VARIANTS), default=sorted(VARIANTS),
                    help="evidence variants scored (default: all)")  # fmt: skip
    ap.add_argument("--no-dsl", action="store_true", help="skip the relevance-feedback table")
    ap.add_argument("--summary", type=Path, help="only print the table of this results.json")
    ap.add_argument("--learned", nargs="*", default=[], choices=sorted({*LEARNED, *LEARNED_FUSED}),
                    help="also the learned evidence variants (issue 19), trained on the "
                    "world's map season")  # fmt: skip
    ap.add_argument("--peers", nargs="*", default=[], metavar="SETTING",
                    help="also DUFOMap at these diagnosis.change.dufomap.DUFOMAP_PRESETS "
                    "settings (e.g. default), beside the default evidence")  # fmt: skip
    ap.add_argument("--pairs", nargs="+", default=[], metavar="MAP:LIVE",
                    help="only these season pairs (default: the demo's)")  # fmt: skip
    ap.add_argument("--no-multimap", action="store_true", help="skip multi-map diagnosis")
    ap.add_argument("--unchanged-kinds", nargs="+", default=[], metavar="KIND",
                    help="score against the exact truth with these simulator kinds unchanged "
                    "(a diagnostic, e.g. crown; writes results-without-KIND.json)")  # fmt: skip
    args = ap.parse_args()
    if args.summary:
        print(summary_table(read_json(args.summary)))
        return
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s %(message)s")
    work = args.work or Path(f"runs/bench-change-detection/s{args.seed}")
    try:  # a wrong kind is said before the world is built
        truth = GroundTruthConfig(unchanged_kinds=tuple(args.unchanged_kinds))
    except ConfigError as err:
        ap.error(str(err))
    prep = prepare(work, args.seed, args.size, tuple(args.pairs))
    cfg = ProtocolConfig(resamples=args.resamples)
    out = work / (f"results-{truth.without}.json" if truth.without else "results.json")
    results: dict[str, Any] = {
        "seed": args.seed,
        "unchanged_kinds": list(truth.unchanged_kinds),
        "variants": {k: to_dict(VARIANTS[k]) for k in args.variants},
        "learned": {
            k: to_dict(from_dict(ChangeNetConfig, LEARNED[learned_net(k)[0]])) for k in args.learned
        },
    }
    variants = {k: VARIANTS[k] for k in VARIANTS if k in args.variants}
    for (map_s, live_s), locs in prep["localizers"].items():
        results[f"{map_s}->{live_s}"] = run_pair(
            work, prep["stacks"], map_s, live_s, locs, args.every, cfg, variants,
            not args.no_dsl, tuple(args.learned), truth,
        )  # fmt: skip
        for setting in args.peers:
            results[f"{map_s}->{live_s}"].setdefault("dufomap", {})[setting] = dufomap_rows(
                work, prep["stacks"], map_s, live_s, args.every, cfg, setting, truth
            )
        write_json(out, results)
    if not args.no_multimap:
        results["multimap"] = multimap_record(
            prep["stacks"], prep["classifier"], prep["demo"], False, truth.unchanged_kinds
        )
        print(f"multi-map vs truth: {results['multimap'].get('truth_scores')}")
    write_json(out, results)
    print(summary_table(results))
    print(f"-> {out}")


if __name__ == "__main__":
    main()
