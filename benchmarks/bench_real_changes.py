"""Change detection on real scans with pasted change truth (issues 18 and 19).

On the real posed scans in ``shared/data`` (KITTI 09 consecutive frames with their poses;
BALM's consecutive frames and its revisit pair), each trial pastes real objects with
``paste_changes`` (its seed = the trial: objects, places, headings), preprocesses the pasted
sessions (``cpu`` preset), and scores against the pasted exact truth:

- ``default (sim)``: the default evidence (the localizer's features of the live image against
  its map twins) through a small classifier trained on the *synthetic* world (sim-to-real:
  trained here on the tiny world, seed 0, unless ``--classifier``);
- ``untrained``: the same evidence through an untrained network of the same architecture (the
  reference every row's ``x untrained`` is over, paired over images);
- ``learned (sim)``: the learned change evidence (issue 19) through a change network trained
  on the tiny world's map season (its five traversals: the cross-traversal pull);
- ``learned (own map)``: the same through a change network trained on the trial's real map
  session alone (one traversal, so ``pairs="self"``: each anchor is its own partner, each side
  with its own seasonal nuisance, objects cut from the other map images pasted in and the
  anchor's own cut out; the live session and the pasted truth are never read);
- ``learned joint (own map)``: the same with the joint network (``CHANGE_NET_PRESETS["joint"]``,
  one view: it reads the live image with its twins and what each sensor saw free);
- ``learned (untrained)``: the change network at its initial weights (what its training adds);
- ``twin pixels``: the map twins compared as raw pixels (no network);
- ``dufomap``: the ray-casting peer (both sessions' scans integrated with their poses, every
  scan, 0.2 m voxels: its ``fine`` preset);

each beside random and the best no-localizer baseline (occupancy, sparsity, range, nearness
of the live image), with paired-bootstrap 95% intervals over the live images of all trials,
and the default and learned rows over DUFOMap. Heights are above each scan's own terrain
(``--terrain-cell-m``, 2 m cells; 0: above one estimated sensor height, as before). Work (the
sim classifier and change networks, pasted folders, the own-map networks) is kept in
``--work``.

    python benchmarks/bench_real_changes.py                 # trials 0-3 (seen in development)
    python benchmarks/bench_real_changes.py --trials 4 5 6 7  # held out

On the 2-vCPU project machine (shared with other jobs): about 1-1.5 minutes a set of four
trials (each trial's own-map change network, 50 steps, 10-15 s of it), so 4-5 minutes for
the three sets, plus about 3 minutes the first time for the tiny world, its classifier (small
CNN, 4 epochs) and its change network (150 steps, about 45 s). Live images of a set: KITTI 3 a
trial, BALM consecutive 6, BALM revisit 3.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from diagnosis.change.dufomap import DUFOMAP_PRESETS, dufomap_changes
from diagnosis.change.fusion import region_means
from diagnosis.change.wfm import WFMConfig, wfm_preset, wfm_windows
from diagnosis.demo import keyed
from diagnosis.evidence.baselines import baseline_maps
from diagnosis.evidence.learn_change import ChangeNetConfig, preset_config, train_change_net
from diagnosis.evidence.registry import (
    EvidenceConfig,
    EvidenceInputs,
    gather_evidence,
    reads_live_free,
)
from diagnosis.evidence.twin import stack_twins, twin_difference
from diagnosis.evidence.visibility import live_seen_free
from diagnosis.localizer.classifier import ClassifierConfig, ClassifierLocalizer, build_model
from diagnosis.localizer.maps import load_localizer
from diagnosis.localizer.train_classifier import train_classifier
from diagnosis.score.protocol import ProtocolConfig, baselines_for, render_protocol, score_maps
from diagnosis.score.scoring import truths_for
from toolkit.core.config import replace
from toolkit.core.io import write_json
from toolkit.datasets import open_session
from toolkit.image.places import PlaceConfig
from toolkit.image.preprocess import PreprocessConfig, preprocess
from toolkit.image.stacks import ImageStack, level_points
from toolkit.learn.training import TrainConfig
from toolkit.score.bootstrap import format_interval, ratio_of_means
from toolkit.score.metrics import cell_level
from toolkit.sim import simulate
from toolkit.truth.paste import PasteConfig, paste_changes

log = logging.getLogger("bench_real_changes")

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
BALM = "balm_realworld_subset"

#: set -> (root under DATA, format, session, map scan indices, live scan indices).
#: BALM's session lists its files in name order: full0, full16, full32, full40 (3) ... full51
#: (14), full64, full80, full96, full112 (18), full113, full114, full128, full144, full160,
#: full174 (24), full175, full176 (26).
SETS: dict[str, tuple[str, str, str, list[int], list[int]]] = {
    "kitti09 consecutive": (".", "kitti", "kitti09_seq09_f3_f10-14", [1, 3, 5], [0, 2, 4]),
    "balm consecutive": (BALM, "pcd", "scans", list(range(3, 15, 2)), list(range(4, 15, 2))),
    "balm revisit": (BALM, "pcd", "scans", [18, 19, 20], [24, 25, 26]),
}
METHODS = (
    "default (sim)", "untrained", "learned (sim)", "learned (own map)", "learned joint (own map)",
    "learned (untrained)", "default (sim) + live views", "learned (own map) + live views",
    "default (sim) full-visibility", "twin pixels", "dufomap",
)  # fmt: skip
#: rows put over DUFOMap beside the default (the learned evidence and the live-view rows)
OVER_DUFOMAP = ("learned (sim)", "learned (own map)", "learned joint (own map)", "learned (untrained)",
           "default (sim) + live views", "learned (own map) + live views",
           "default (sim) full-visibility")  # fmt: skip
#: the seen-through evidence also reads what this many other live scans saw free (opt-in)
LIVE_VIEWS = 4
TWINS = 3  # map views compared (the map halves hold 3-6 scans)
#: the peer at its ``fine`` preset (0.2 m voxels) integrating every scan: its default (every
#: 12th, chosen on the simulator's 10 Hz sessions) integrates only the first of these 3-6 scan
#: sessions, and its 0.3 m voxels lose the added objects on the revisit pair (trials 0-3, cell
#: mAP KITTI / BALM consecutive / revisit: default 0.692 / 0.197 / 0.202, every scan 0.720 /
#: 0.472 / 0.202, fine with every scan 0.722 / 0.433 / 0.814, paper 0.681 / 0.430 / 0.715)
DUFOMAP = replace(DUFOMAP_PRESETS["fine"], map_every=1, live_every=1)
#: heights above each scan's own terrain (toolkit.image.terrain): BALM's ground slopes 2-6 deg,
#: so one sensor height cut the revisit's two visits differently (cell mAP of the default
#: evidence 0.118 -> 0.709, trials 0-3; the learned evidence over the untrained network on BALM
#: consecutive 0.95 -> 1.01, held out 0.97 -> 1.03; KITTI's flat road about the same)
TERRAIN_CELL_M = 2.0
#: farthest an object is pasted from the scan it is placed by [m] (PasteConfig's default); on
#: the revisit's clean band the pasted objects are then nearly all that is near the sensor, and
#: the nearness baseline scores 0.96-0.98 (``--paste-max-range-m 35`` spreads them out)
PASTE_RANGE_M = 20.0


#: the joint network's partner is its own anchor on a one-traversal map: its pose is jittered
#: (registration error) so that it meets some nuisance between "visits"
JOINT_JITTER = {"jitter_m": 0.3, "jitter_deg": 1.0}


def sim_world(work: Path) -> Any:
    """The tiny synthetic world, seed 0, preprocessed (cached in ``work``)."""
    data = work / "sim-world"
    simulate(data, "tiny", 0, progress=False)
    return preprocess(data, progress=False)


def sim_change_net(work: Path, steps: int) -> Path:
    """A change network trained on the tiny world's map season (its five traversals: the
    cross-traversal pull), the world the sim classifier is trained on (cached in ``work``)."""
    stacks = sim_world(work)
    cfg = ChangeNetConfig(steps=steps)
    return train_change_net(stacks.stacks[stacks.map_session], cfg, work / "change-net-sim")


def untrained_change_net(work: Path) -> Path:
    """The change network's architecture at its initial weights (seed 0; one step at a
    learning rate of 1e-9), the reference of what training the change network adds."""
    stacks = sim_world(work)
    cfg = ChangeNetConfig(pairs="self", steps=1, lr=1e-9)
    return train_change_net(stacks.stacks[stacks.map_session], cfg, work / "change-net-untrained")


def own_change_net(mstack: ImageStack, out: Path, steps: int, joint: bool = False) -> Path:
    """A change network trained on the real map session alone (the trial's ``map``: one
    traversal, so ``pairs="self"``: the partner of an anchor is the anchor itself, each side
    with its own seasonal nuisance, objects cut from the other map images pasted in and the
    anchor's own cut out; ``joint``: the joint preset's network, one view). The live session
    and the pasted truth are never read."""
    extra = {"views": 1, **JOINT_JITTER} if joint else {}
    config = preset_config("joint" if joint else "features", pairs="self", steps=steps, **extra)
    return train_change_net(mstack, config, out)


def sim_classifier(work: Path, epochs: int) -> Path:
    """A small classifier trained on the tiny synthetic world, seed 0 (cached in ``work``)."""
    stacks = sim_world(work)
    base = ClassifierConfig()
    cfg = replace(base, train=TrainConfig(epochs=epochs, seed=0, device="cpu"))
    run = train_classifier(stacks, keyed(work / "runs", "classifier", cfg), cfg, resume=True)
    return run.best_path


def ground_offset(fmt: str, root: Path, session: str, indices: list[int]) -> float | None:
    """Sensor height above ground [m] for the BEV band: KITTI's known 1.73 m (None), else the
    median over the scans of the 10th percentile of the *levelled* z within 1.5-6 m.

    preprocess's own estimate (5th percentile of the unlevelled z within 3-15 m) reads
    2.5-3.2 m on BALM's scans, whose ground falls away around the robot: the 0.5-1.5 m band
    then misses every pasted object (no changed cell at all on the revisit pair).
    """
    if fmt == "kitti":
        return None
    scans = open_session(fmt, root, session)
    levels = []
    for i in indices:
        p = level_points(scans[i].points, scans[i].pose)
        r = np.hypot(p[:, 0], p[:, 1])
        levels.append(float(np.percentile(p[(r > 1.5) & (r < 6.0), 2], 10)))
    return -float(np.median(levels))


def run_trial(
    name: str, trial: int, work: Path, sim: ClassifierLocalizer, untrained: ClassifierLocalizer,
    nets: dict[str, Path], own_steps: int, terrain_cell_m: float = 0.0,
    max_range_m: float = PASTE_RANGE_M,
) -> dict[str, Any]:  # fmt: skip
    """Paste, preprocess, truth, every method's maps for one trial of one set (``nets``: the
    change networks not trained on this trial's map, by row; ``terrain_cell_m``: the band
    above each scan's own terrain instead of one estimated sensor height; ``max_range_m``: the
    farthest an object is pasted from its scan)."""
    folder, fmt, session, m_idx, l_idx = SETS[name]
    band = f"-terrain{terrain_cell_m:g}" if terrain_cell_m else ""
    reach = f"-range{max_range_m:g}" if max_range_m != PASTE_RANGE_M else ""
    here = work / name.replace(" ", "-") / f"trial{trial}{band}{reach}"
    pasted = here / "pasted"
    paste_changes(
        DATA / folder, pasted, format=fmt, session=session, map_scans=m_idx, live_scans=l_idx,
        config=PasteConfig(seed=trial, max_range_m=max_range_m),
    )  # fmt: skip
    offset = None if terrain_cell_m else ground_offset(fmt, DATA / folder, session, m_idx + l_idx)
    config = PreprocessConfig(
        height_offset_m=offset, terrain_cell_m=terrain_cell_m, map_session="map",
        places=PlaceConfig(min_images=1),
    )  # fmt: skip
    stacks = preprocess(pasted, here / "stacks", config, progress=False)
    live, mstack = stacks.stacks["live"], stacks.stacks["map"]
    ids = np.arange(len(live.scan_index))
    truths = truths_for(stacks, "map", "live", ids, "exact", cache=here, progress=False)
    images = torch.from_numpy(live.float_images(ids))
    wfm = WFMConfig()
    twins = stack_twins(
        images, live.poses[ids], mstack, min(TWINS, len(mstack.scan_index)),
        free=True,  # the joint network reads the twins' own free space
    )  # fmt: skip
    assert live.bev is not None
    windows = wfm_windows(wfm, ids, *images.shape[-2:])
    maps: dict[str, np.ndarray] = {}
    values: dict[str, np.ndarray] = {}
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    own_net = own_change_net(mstack, here / "change-net", own_steps)
    train_s = time.perf_counter() - t0
    own_joint = own_change_net(mstack, here / "change-net-joint", own_steps, joint=True)
    evidence = replace(wfm.evidence, twins=twins.views.shape[1])
    learned = replace(evidence, kind="learned")
    runs: list[tuple[str, ClassifierLocalizer, EvidenceConfig]] = [
        ("default (sim)", sim, evidence), ("untrained", untrained, evidence),
        ("learned (own map)", sim, replace(learned, model=str(own_net))),
        ("learned joint (own map)", sim, replace(learned, model=str(own_joint))),
        *((m, sim, replace(learned, model=str(p))) for m, p in nets.items()),
        # + what the trial's other live scans saw free (the removed side; opt-in)
        ("default (sim) + live views", sim, replace(evidence, live_views=LIVE_VIEWS)),
        ("learned (own map) + live views", sim,
         replace(learned, model=str(own_net), live_views=LIVE_VIEWS)),
        # + the added side too (--preset full-visibility)
        ("default (sim) full-visibility", sim,
         replace(wfm_preset("full-visibility").evidence, twins=evidence.twins)),
    ]  # fmt: skip
    for method, loc, ev_cfg in runs:
        t0 = time.perf_counter()
        x = EvidenceInputs(
            loc, images, torch.zeros(len(ids), dtype=torch.long), windows, "keep", twins.views,
            live.bev.resolution_m, twin_free=twins.free,
        )  # fmt: skip
        if reads_live_free(ev_cfg):
            x.live_free = live_seen_free(live, ids, ev_cfg.live_views, ev_cfg.seen_reach_m)
        ev = gather_evidence(x, ev_cfg, wfm.fusion)
        maps[method], values[method] = ev.maps.numpy(), ev.values.numpy()
        seconds[method] = (time.perf_counter() - t0) / len(ids)
    raw = torch.stack(
        [twin_difference(images, twins.views[:, j]) for j in range(twins.views.shape[1])]
    ).amin(0)
    maps["twin pixels"] = raw.numpy()
    values["twin pixels"] = region_means(raw, windows, "keep").numpy()
    t0 = time.perf_counter()
    duf = dufomap_changes(
        open_session(fmt, pasted, "map"), open_session(fmt, pasted, "live"),
        live.scan_index[ids], live.bev, config=DUFOMAP,
    )  # fmt: skip
    maps["dufomap"] = duf.maps
    seconds["dufomap"] = (time.perf_counter() - t0) / len(ids)
    return {
        "truths": truths,
        "maps": maps,
        "values": values,
        "windows": windows.numpy(),
        "baselines": baseline_maps(images),
        "seconds": seconds,
        "own_net_train_s": train_s,
        "changed_cells": [int(t.changed.sum()) for t in truths],
    }


def score_set(trials: list[dict[str, Any]], cfg: ProtocolConfig) -> dict[str, Any]:
    """Pool the trials' live images and score every method by the protocol."""
    truths = [t for r in trials for t in r["truths"]]
    base = baselines_for(
        {k: np.concatenate([r["baselines"][k] for r in trials]) for k in trials[0]["baselines"]},
        truths,
    )
    windows = np.concatenate([r["windows"] for r in trials])
    out: dict[str, Any] = {"images": len(truths), "trials": len(trials)}
    aps: dict[str, np.ndarray] = {}
    for method in METHODS:
        maps = np.concatenate([r["maps"][method] for r in trials])
        vals = [r["values"].get(method) for r in trials]
        has_values = vals[0] is not None
        fig = score_maps(
            maps, truths, base, config=cfg,
            values=np.concatenate(vals) if has_values else None,
            windows=windows if has_values else None,
        )  # fmt: skip
        fig["seconds_per_image"] = float(
            np.mean([r["seconds"].get(method, np.nan) for r in trials])
        )
        out[method] = fig
        aps[method] = cell_level(maps, truths, cells="occupied").ap
        print(render_protocol(f"  {method}", fig), flush=True)
    for method in METHODS:  # cell mAP over the untrained network's, paired over images
        out[method]["x_untrained"] = ratio_of_means(
            aps[method], aps["untrained"], resamples=cfg.resamples, seed=cfg.seed
        ).to_dict()
    out["default_over_dufomap"] = ratio_of_means(
        aps["default (sim)"], aps["dufomap"], resamples=cfg.resamples, seed=cfg.seed
    ).to_dict()
    out["learned_over_dufomap"] = {
        m: ratio_of_means(aps[m], aps["dufomap"], resamples=cfg.resamples, seed=cfg.seed).to_dict()
        for m in OVER_DUFOMAP
    }
    out["own_over_untrained_net"] = ratio_of_means(
        aps["learned (own map)"], aps["learned (untrained)"], resamples=cfg.resamples, seed=cfg.seed
    ).to_dict()  # what training on the map session adds to the change network
    out["own_net_train_s"] = float(np.mean([r["own_net_train_s"] for r in trials]))
    return out


def table(results: dict[str, Any]) -> str:
    rows = [
        "| scans | method | images | cell mAP | x random | x best baseline | added x baseline "
        "| removed x baseline | region x baseline | x untrained | s / image |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, per in results["sets"].items():
        for method in METHODS:
            f = per[method]
            c = f["cell"]
            reg = f.get("region", {})
            region = format_interval(reg["x_baseline"]) if "x_baseline" in reg else "-"
            rows.append(
                f"| {name} | {method} | {per['images']} | {c['all']['map']:.3f} "
                f"| {format_interval(c['all']['x_random'])} | {format_interval(c['all']['x_baseline'])} "
                f"| {format_interval(c['added']['x_baseline'])} | {format_interval(c['removed']['x_baseline'])} "
                f"| {region} | {format_interval(f['x_untrained'])} | {f['seconds_per_image']:.2f} |"
            )
        duf = {"default": per["default_over_dufomap"], **per.get("learned_over_dufomap", {})}
        rows.append(
            f"| {name} | over dufomap | | | "
            + "; ".join(f"{m}: {format_interval(v)}" for m, v in duf.items())
            + f"; learned (own map) over learned (untrained): "
            f"{format_interval(per['own_over_untrained_net'])}"
            + f" | best baseline: {per['default (sim)']['cell']['all']['baseline']} "
            f"(mAP {per['default (sim)']['cell']['all']['baseline_map']:.3f}) | | | | | |"
        )
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trials", type=int, nargs="+", default=[0, 1, 2, 3], help="paste seeds")
    ap.add_argument("--sets", nargs="+", choices=sorted(SETS), default=list(SETS))
    ap.add_argument("--work", type=Path, default=Path("runs/bench-real-changes"))
    ap.add_argument("--classifier", type=Path, help="a classifier checkpoint trained on the sim")
    ap.add_argument("--epochs", type=int, default=4, help="sim classifier epochs (tiny world)")
    ap.add_argument("--sim-net-steps", type=int, default=150,
                    help="steps of the change network trained on the tiny world's map season")  # fmt: skip
    ap.add_argument("--own-net-steps", type=int, default=50,
                    help="steps of the change network trained on each real map session")  # fmt: skip
    ap.add_argument("--terrain-cell-m", type=float, default=TERRAIN_CELL_M,
                    help="heights above each scan's own terrain on cells of this side [m] "
                    "(0: above one estimated sensor height)")  # fmt: skip
    ap.add_argument("--paste-max-range-m", type=float, default=PASTE_RANGE_M,
                    help="farthest an object is pasted from its scan [m]")  # fmt: skip
    ap.add_argument("--resamples", type=int, default=1000)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s %(message)s")
    if not DATA.is_dir():
        print(f"skipped: the real scans are not at {DATA} (shared/data beside the checkout)")
        return
    missing = [n for n in args.sets if not (DATA / SETS[n][0]).is_dir()]
    if missing:
        print(f"skipped: {missing}: their scans are not under {DATA}")
        return
    torch.set_num_threads(min(2, torch.get_num_threads()))  # OMP_NUM_THREADS=1 keeps one
    ckpt = args.classifier or sim_classifier(args.work, args.epochs)
    t0 = time.perf_counter()
    sim_net = sim_change_net(args.work, args.sim_net_steps)
    print(f"sim change net: {time.perf_counter() - t0:.0f} s", flush=True)
    nets = {"learned (sim)": sim_net, "learned (untrained)": untrained_change_net(args.work)}
    sim, _ = load_localizer("classifier", ckpt, device="cpu")
    assert isinstance(sim, ClassifierLocalizer)
    torch.manual_seed(0)
    net = build_model(ClassifierConfig(), 1, len(sim.places))
    untrained = ClassifierLocalizer(net, sim.place_table, (1, 128, 128))
    cfg = ProtocolConfig(resamples=args.resamples)
    results: dict[str, Any] = {
        "trials": args.trials, "classifier": str(ckpt), "sim_change_net": str(sim_net),
        "own_net_steps": args.own_net_steps, "terrain_cell_m": args.terrain_cell_m,
        "paste_max_range_m": args.paste_max_range_m, "sets": {},
    }  # fmt: skip
    for name in args.sets:
        t0 = time.perf_counter()
        terrain, reach = args.terrain_cell_m, args.paste_max_range_m
        trials = [
            run_trial(name, t, args.work, sim, untrained, nets, args.own_net_steps, terrain, reach)
            for t in args.trials
        ]
        print(f"{name}: {len(args.trials)} trials, {time.perf_counter() - t0:.0f} s; changed cells per image "
              f"{np.mean([c for r in trials for c in r['changed_cells']]):.0f}", flush=True)  # fmt: skip
        results["sets"][name] = score_set(trials, cfg)
        write_json(args.work / "results.json", results)
    print(table(results))
    print(f"-> {args.work / 'results.json'}")


if __name__ == "__main__":
    main()
