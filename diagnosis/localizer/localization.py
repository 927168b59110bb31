"""Localization quality of both localizers and the baselines, per query set.

``evaluate_localization(stacks, ...)`` is what ``mapdiag localize`` and the notebooks call. The
query sets are the held-out traversal of the map session and every other session. For each:
the classifier's place top-1 / top-5 (also excluding scans near a cell boundary, where the
place partition itself caps any classifier), and recall@N at several radii for the learned
descriptor, Scan Context and raw BEV, always printed with the recall protocol. With
``refine``, the retrieval's coarse pose (the top-1 neighbour's) is refined by registering
the live scan to the retrieved map scan (seed 002's second step, which the paper leaves out).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from diagnosis.change.detect import check_localizer_inputs
from diagnosis.evidence.engine import localize
from diagnosis.localizer.classifier import ClassifierLocalizer
from retrieval.baselines import (
    ScanContextDatabase,
    build_raw_bev_index,
    image_ranker,
    rank_all,
    raw_bev_embed,
    scan_context_ranker,
)
from retrieval.evaluate import RecallResult, default_exclusion, recall_at_n, render_recall_table
from retrieval.index import DescriptorIndex
from retrieval.localizer import RetrievalLocalizer
from toolkit.core.config import check_fields, from_dict, param
from toolkit.core.geometry import pose_error
from toolkit.datasets import open_session
from toolkit.image.places import boundary_distance
from toolkit.image.preprocess import PreprocessResult, open_stacks
from toolkit.image.stacks import ImageStack
from toolkit.learn.checkpoint import read_header
from toolkit.learn.splits import SplitConfig, map_splits

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LocalizeConfig:
    radii_m: tuple[float, ...] = param((2.0, 5.0, 10.0, 25.0), "positive radii [m]", "> 0")
    n_max: int = param(25, "largest N of recall@N", ">= 1")
    boundary_m: float = param(
        5.0, "also report top-1 without scans this close to a cell edge", ">= 0"
    )
    every: int = param(1, "use every k-th query image", ">= 1")
    baselines: bool = param(True, "also evaluate Scan Context and raw BEV retrieval")
    refine: bool = param(False, "refine the coarse pose by registration and report errors")
    refine_queries: int = param(
        40, "query scans per set to refine (registration is costly)", ">= 1"
    )
    refine_method: Literal["icp", "kiss-icp"] = param(
        "icp", "registration of the refine step: icp (open3d, multi-scale) or kiss-icp (the peer)"
    )

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("n_max", "every", "refine_queries"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.radii_m or min(self.radii_m) <= 0 or self.boundary_m < 0:
            raise ValueError(
                f"radii_m must be positive and boundary_m >= 0, got radii_m={list(self.radii_m)}, "
                f"boundary_m={self.boundary_m}"
            )


@dataclass
class QuerySet:
    name: str
    stack: ImageStack
    indices: np.ndarray


@dataclass
class LocalizationReport:
    classifier: dict[str, dict[str, float]] = field(default_factory=dict)
    recall: dict[str, list[RecallResult]] = field(default_factory=dict)
    refinement: dict[str, dict[str, float]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "classifier": self.classifier,
            "recall": {k: [r.to_dict() for r in v] for k, v in self.recall.items()},
            "refinement": self.refinement,
        }

    def render(self) -> str:
        lines = []
        if self.classifier:
            lines.append("classifier place accuracy")
            lines.append(
                f"{'query set':<24}{'n':>6}{'top-1':>8}{'top-5':>8}{'top-1 far':>11}{'n far':>7}"
            )
            for name, r in self.classifier.items():
                lines.append(
                    f"{name:<24}{int(r['n']):>6}{r['top1']:>8.3f}{r['top5']:>8.3f}"
                    f"{r['top1_far']:>11.3f}{int(r['n_far']):>7}"
                )
            lines.append("  (far: more than boundary_m from every place-cell edge)")
        for name, results in self.recall.items():
            lines += ["", f"retrieval recall@N (%), queries: {name}", render_recall_table(results)]
        if self.refinement:
            lines += ["", "coarse-to-fine pose (median translation m / rotation deg)"]
            for name, r in self.refinement.items():
                lines.append(
                    f"{name:<24}before {r['t_before_m']:.2f} m / {r['r_before_deg']:.2f} deg"
                    f"   after {r['t_after_m']:.2f} m / {r['r_after_deg']:.2f} deg"
                    f"   ({int(r['n'])} scans, {int(r['accepted'])} registrations accepted)"
                )
        return "\n".join(lines)


def query_sets(stacks: PreprocessResult, split: SplitConfig, every: int = 1) -> list[QuerySet]:
    """The held-out traversal of the map session, then every other session (in places)."""
    out = []
    map_stack = stacks.stacks[stacks.map_session]
    splits = map_splits(map_stack.traversals, map_stack.places >= 0, split)
    if len(splits.test):
        out.append(QuerySet(f"{stacks.map_session} held-out", map_stack, splits.test[::every]))
    for name, stack in stacks.stacks.items():
        if name != stacks.map_session:
            out.append(QuerySet(name, stack, np.flatnonzero(stack.places >= 0)[::every]))
    return out


def classifier_accuracy(
    localizer: ClassifierLocalizer, qs: QuerySet, boundary_m: float
) -> dict[str, float]:
    images = torch.from_numpy(qs.stack.float_images(qs.indices))
    targets = qs.stack.places[qs.indices]
    out = localize(localizer, images, targets)
    far = boundary_distance(qs.stack.xy[qs.indices], localizer.place_table.config) > boundary_m
    far_acc = (
        localize(localizer, images[torch.from_numpy(far)], targets[far])
        if far.any()
        else {"top1": np.nan}
    )
    return {**out, "top1_far": far_acc["top1"], "n_far": float(far.sum())}


def _session(stacks: PreprocessResult, name: str) -> Any:
    data, fmt = stacks.source
    return open_session(fmt, data, name)


def evaluate_localization(
    stacks: str | Path | PreprocessResult,
    *,
    classifier: str | Path | None = None,
    descriptor: str | Path | None = None,
    index: str | Path | None = None,
    config: LocalizeConfig | None = None,
    device: str = "auto",
    progress: bool = True,
) -> LocalizationReport:
    """Evaluate whichever localizers are given on every query set (module docstring)."""
    config = config or LocalizeConfig()
    stacks = stacks if isinstance(stacks, PreprocessResult) else open_stacks(stacks)
    report = LocalizationReport()
    split = SplitConfig()
    if classifier is not None:
        head = read_header(classifier)
        split = from_dict(SplitConfig, head["config"]["split"])
        clf = ClassifierLocalizer.load(classifier, device)
        for qs in query_sets(stacks, split, config.every):
            check_localizer_inputs(clf, qs.stack, qs.stack.places[qs.indices])
            report.classifier[qs.name] = classifier_accuracy(clf, qs, config.boundary_m)
    if descriptor is not None and index is not None:
        _retrieval(stacks, report, Path(descriptor), Path(index), config, device, progress)
    return report


def _retrieval(
    stacks: PreprocessResult,
    report: LocalizationReport,
    descriptor: Path,
    index_dir: Path,
    config: LocalizeConfig,
    device: str,
    progress: bool,
) -> None:
    loc = RetrievalLocalizer.from_files(descriptor, index_dir, stacks.out / "places.csv", device)
    db: DescriptorIndex = loc.index
    map_stack = stacks.stacks[stacks.map_session]
    db_items = np.asarray(db.image_index)
    split = from_dict(SplitConfig, db.header.get("split", {}))
    fetch = max(config.n_max + 10, 30)
    raw = build_raw_bev_index(map_stack, db_items) if config.baselines else None
    sc_db = None
    if config.baselines:
        map_session = _session(stacks, stacks.map_session)
        sc_db = ScanContextDatabase.from_stack(map_session, map_stack, db_items)
    for qs in query_sets(stacks, split, config.every):
        check_localizer_inputs(loc, qs.stack, qs.stack.places[qs.indices])
        rankers = {"descriptor": image_ranker(loc.neighbours, qs.stack, fetch)}
        if raw is not None:
            rankers["raw BEV"] = image_ranker(_raw_neighbours(raw), qs.stack, fetch)
        if sc_db is not None:
            session = _session(stacks, qs.stack.session)
            rankers["Scan Context"] = scan_context_ranker(sc_db, session, qs.stack, fetch)
        exclusion = default_exclusion(
            qs.stack.session, qs.stack.traversals[qs.indices], list(db.item_sessions), db.traversals
        )
        report.recall[qs.name] = [
            recall_at_n(
                qs.stack.xy[qs.indices],
                rank_all(ranker, qs.indices, progress=progress and name == "Scan Context"),
                db.xy,
                config.radii_m,
                config.n_max,
                exclusion=exclusion,
                name=name,
            )
            for name, ranker in rankers.items()
        ]
        if config.refine:
            report.refinement[qs.name] = refine_poses(
                stacks, loc, qs, config.refine_queries, config.refine_method
            )


def _raw_neighbours(raw: DescriptorIndex) -> Any:
    """The raw-BEV index as a ``neighbours(images, n)`` function."""
    embed = raw_bev_embed(int(raw.header["descriptor"]["raw_bev"]["size"]))

    def neighbours(images: torch.Tensor, n: int) -> tuple[np.ndarray, np.ndarray]:
        return raw.search(embed(images).numpy(), n)

    return neighbours


def refine_poses(
    stacks: PreprocessResult,
    loc: RetrievalLocalizer,
    qs: QuerySet,
    n: int,
    method: Literal["icp", "kiss-icp"] = "icp",
) -> dict[str, float]:
    """Coarse pose (top-1 neighbour's) vs. after registering the live scan to that map scan
    with ``method`` (``benchmarks/bench_registration.py`` compares the two)."""
    from toolkit.truth.registration import RegistrationConfig, register

    refine_config = RegistrationConfig(
        method=method, global_fallback=False, voxel_sizes_m=(2.0, 1.0, 0.5, 0.25)
    )

    picks = qs.indices[np.linspace(0, len(qs.indices) - 1, min(n, len(qs.indices))).astype(int)]
    live_session = _session(stacks, qs.stack.session)
    db = loc.index
    sessions = {name: _session(stacks, name) for name in db.session_names}
    _, nn = loc.neighbours(torch.from_numpy(qs.stack.float_images(picks)), 1)
    before, after, accepted = [], [], 0
    for item, db_pos in zip(picks, nn[:, 0]):
        if db_pos < 0:
            continue
        live = live_session.read(int(qs.stack.scan_index[item]), labels=False)
        name = db.session_names[int(db.sessions[db_pos])]
        map_stack = stacks.stacks[name]
        ref = sessions[name].read(
            int(map_stack.scan_index[int(db.image_index[db_pos])]), labels=False
        )
        coarse = ref.pose
        # The coarse pose is metres off, not arbitrary: multi-scale ICP from it, no global
        # search (FPFH + RANSAC costs seconds per scan and rarely helps from this close).
        reg = register(live.points, ref.points, np.eye(4), refine_config)
        refined = ref.pose @ reg.transform if reg.accepted else coarse
        accepted += int(reg.accepted)
        before.append(pose_error(coarse, live.pose))
        after.append(pose_error(refined, live.pose))
    if not before:
        return {}
    b, a = np.array(before), np.array(after)
    return {
        "n": float(len(b)),
        "accepted": float(accepted),
        "t_before_m": float(np.median(b[:, 0])),
        "r_before_deg": float(np.degrees(np.median(b[:, 1]))),
        "t_after_m": float(np.median(a[:, 0])),
        "r_after_deg": float(np.degrees(np.median(a[:, 1]))),
    }
