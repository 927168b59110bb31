"""What counts as evidence of change: the registry of evidence kinds a detector can use.

Issue 10's study (``benchmarks/bench_change_detection.py``, notebook 04) decided between them.
A masked query fails mostly because its window holds little static structure, changed or
not, so the seeds' literal evidence (``failure``) tracks emptiness; the live answer has to be
contrasted with the map's own answer for the same region, the *map twin* (the map image
nearest the live pose, moved into the live frame: :mod:`diagnosis.evidence.twin`). Kinds, each one
function from the same inputs to per-pixel maps and per-window values (higher = change):

* ``failure`` (seeds 000/001): the live window's failure, rank or ``-log p``, with the entropy
  policy of :class:`diagnosis.change.fusion.FusionConfig`; windows fused per pixel.
* ``twin-failure``: the live window's ``-log p`` minus the twin window's (the paired control).
* ``twin-answers``: the Jensen-Shannon divergence between the localizer's whole answers (PDVs)
  to the live window and to the twin window: an unchanged region gets the same answer however
  little it tells; seed 001's consistency between synthetic maps, made pairwise.
* ``twin-features``: the localizer's own features of the live image against those of the twin
  (cosine distance per feature cell, shift-tolerant by ``tolerance_m``), the smallest over the
  ``twins`` nearest map images (a difference one view of the map explains, by its viewpoint
  or its sampling, is no change), upsampled to pixels; a window's value is the mean over its
  evidence region's occupied pixels (``region``). Features of a masked window equal the
  full image's inside it (up to the first layers' few-pixel reach across its border), so one
  forward pass per image answers every window: no query is made.

* ``learned`` (issue 19): as ``twin-features``, through a change network trained on the map
  season alone to tell pasted objects from cross-traversal nuisance
  (:mod:`diagnosis.evidence.learn_change`; weights file ``model``), with the same ``twins``
  and ``region`` (features matched within the network's own training tolerance).

Both twin-features and learned take ``seen_through`` (issues 18/19): a weight times the share
of the map twins occupied where the live sensor saw free space (2D ray casting on the live
image, :mod:`diagnosis.evidence.visibility`) is added to the feature distance, so a removed
object the live rays passed through outranks empty space the sensor never reached.
``seen_added`` is the other side: a weight times the share of the twins whose own sensor saw
free space where the live image is occupied (an added object; needs ``EvidenceInputs.twin_free``).

Only the twin kinds (and ``learned``) can find removed objects (a live image shows them as empty space); their
map twin is the localizer's own map data (classifier: its training images; retrieval: its
database), never a separately built background model.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F

from diagnosis.change.fusion import FusionConfig, fuse, mean_fusion, query_values, region_means
from diagnosis.evidence.engine import QueryResults, run_queries
from diagnosis.localizer.protocol import FeatureLocalizer, Localizer
from toolkit.core.config import FieldError, check_fields, param
from toolkit.image.masks import MaskMode


@dataclass(frozen=True)
class EvidenceConfig:
    kind: str = param(
        "twin-features",
        "evidence of change: twin-features (the localizer's features against the map's), "
        "twin-answers (its answers to live and map windows), twin-failure (live minus map "
        "window failure), failure (the live window's failure, the seeds') or learned (a "
        "change network trained on the map season, against the map's: --wfm-evidence-model)",
    )
    level: int = param(
        0, "twin-features: feature map compared (0 = the localizer's finest)", ">= 0"
    )
    tolerance_m: float = param(
        1.2,
        "twin-features: a feature matched within this shift is no change [m], in whole feature"
        " cells (none at the cpu preset's 2.4 m level-0 cells; finer images get one or more)",
        ">= 0",
    )
    region: Literal["all", "occupied"] = param(
        "occupied", "twin-features: a window's value is its mean over all / occupied pixels"
    )
    twins: int = param(
        5, "twin-features: map images compared, nearest first; a change differs from all", ">= 1"
    )
    model: str = param(
        "",
        "learned: the change network's weights file (change.safetensors, trained on the map "
        "season by diagnosis.evidence.learn_change.train_change_net)",
    )
    seen_through: float = param(
        # seed 0 WI->SP removed cell mAP 0.147 at 4 (2: 0.144, 8: 0.147); held on seed 2
        4.0,
        "twin-features, learned: weight of the seen-through evidence added to the feature "
        "distance, the share of map twins occupied where the live sensor saw free space (a "
        "removed object; 0 = off: the localizer's features alone; diagnosis.evidence.visibility)",
        ">= 0",
    )
    seen_reach_m: float = param(
        40.0,
        "twin-features, learned, with seen_through: how far a live ray with no hit in the "
        "height band is trusted to have passed [m] (0 = such a ray says nothing)",
        ">= 0",
    )
    seen_added: float = param(
        # off until the lead decides; seed 0 WI->SP cell mAP over seen-through alone, classifier
        # 0.5 / 1 / 2: 1.07 / 1.10 / 1.09 (2 costs removed AP 3%); at 1 on seed 2: 1.05-1.11x
        0.0,
        "twin-features, learned: weight of the added side of the seen-through evidence, the "
        "share of map twins whose own sensor saw free space where the live image is occupied "
        "(an added object; 0 = off; the twins' free space is ray cast only when above 0)",
        ">= 0",
    )
    live_views: int = param(
        0,
        "twin-features, learned, with seen_through: also what this many nearby scans of the "
        "live session saw free, warped into each live frame (a removed object hidden from one "
        "scan is seen through from another; diagnosis.evidence.visibility.live_seen_free)",
        ">= 0",
    )

    def __post_init__(self) -> None:
        check_fields(self)
        if self.kind not in EVIDENCE:
            raise FieldError(
                "EvidenceConfig", "kind",
                f"must be one of {', '.join(EVIDENCE)} (got {self.kind!r})",
            )  # fmt: skip

    @property
    def needs_twin(self) -> bool:
        return self.kind.startswith("twin-") or self.kind == "learned"


def unread_settings(config: EvidenceConfig) -> dict[str, str]:
    """The evidence and fusion settings of a detector (WFM, DSL) that its evidence kind
    ``config.kind`` does not read: dotted path under the detector's config -> which kinds read
    it (``mapdiag detect`` refuses such a flag when it is given)."""
    kind = config.kind
    unread: dict[str, str] = {}
    if kind != "failure":
        for name in ("evidence", "rank_fusion", "entropy_policy", "entropy_threshold"):
            unread[f"fusion.{name}"] = "evidence kind failure"
    if kind != "twin-features":
        for name in ("level", "tolerance_m"):
            unread[f"evidence.{name}"] = "evidence kind twin-features"
    if kind not in ("twin-features", "learned"):
        for name in ("region", "twins", "seen_through", "seen_reach_m", "seen_added",
                     "live_views"):  # fmt: skip
            unread[f"evidence.{name}"] = "evidence kinds twin-features, learned"
    elif config.seen_through == 0:
        for name in ("seen_reach_m", "live_views"):
            unread[f"evidence.{name}"] = "a --*-evidence-seen-through above 0"
    if kind != "learned":
        unread["evidence.model"] = "evidence kind learned"
    return unread


@dataclass
class EvidenceInputs:
    """Live images ``[B, C, H, W]``, their places ``[B]``, windows ``[B, M, 4]`` and mode; the
    warped map twins ``[B, K, C, H, W]`` nearest first, or ``[B, C, H, W]`` for one (twin
    kinds; :attr:`diagnosis.evidence.twin.Twins.views`); the pixel size [m] of the images;
    ``twin_free``: what the twins' own sensors saw free in the live frames (``seen_added``;
    :attr:`diagnosis.evidence.twin.Twins.free`)."""

    localizer: Localizer
    images: torch.Tensor
    targets: torch.Tensor
    windows: torch.Tensor
    mode: MaskMode
    twins: torch.Tensor | None = None
    resolution_m: float = 1.0
    chunk_size: int = 256
    answers: dict[str, QueryResults] | None = None  # "live" / "twin", with PDVs: replayed
    twin_free: torch.Tensor | None = None  # bool [B, K, H, W]: Twins.free (seen_added)
    live_free: torch.Tensor | None = None  # bool [B, H, W]: live_seen_free (live_views)


@dataclass
class Evidence:
    """maps float32 ``[B, H, W]``, values float32 ``[B, M]``, the live queries (None when the
    kind made none) and the twin's."""

    maps: torch.Tensor
    values: torch.Tensor
    queries: QueryResults | None
    twin_queries: QueryResults | None = None


def ask(x: EvidenceInputs, side: str = "live") -> QueryResults:
    """The localizer's answers (with PDVs) to the windows of the live images or the twins;
    given ``answers`` are replayed (an answer does not depend on when it is asked, so kinds
    and studies share one set of queries)."""
    if x.answers is not None and side in x.answers:
        return x.answers[side]
    images = x.images if side == "live" else _twins(x)
    return run_queries(
        x.localizer, images, x.targets, x.windows, x.mode, chunk_size=x.chunk_size,
        keep_pdv=True,
    )  # fmt: skip


def _views(x: EvidenceInputs) -> torch.Tensor:
    """The twins as ``[B, K, C, H, W]``."""
    if x.twins is None:
        raise ValueError("this evidence compares with the map twin: pass the twin images")
    views = x.twins[:, None] if x.twins.ndim == 4 else x.twins
    if views.ndim != 5 or views.shape[:1] + views.shape[2:] != x.images.shape:
        raise ValueError(f"twins {list(x.twins.shape)} do not match images {list(x.images.shape)}")
    return views


def reads_live_free(config: EvidenceConfig) -> bool:
    """Whether the evidence reads the live session's free space (``EvidenceInputs.live_free``,
    from :func:`diagnosis.evidence.visibility.live_seen_free`): ``live_views`` with the
    seen-through evidence on."""
    return config.live_views > 0 and config.seen_through > 0


def reads_twin_free(config: EvidenceConfig) -> bool:
    """Whether the evidence reads the map twins' own free space (``EvidenceInputs.twin_free``,
    from ``stack_twins(..., free=True)``): the added side of the seen-through evidence, or a
    joint change network that reads free space."""
    if config.seen_added > 0:
        return True
    if config.kind == "learned" and config.model:
        from diagnosis.evidence.learned import change_net

        net = change_net(config.model).config
        return net.compare == "joint" and net.visibility
    return False


def _free(x: EvidenceInputs, config: EvidenceConfig) -> torch.Tensor:
    """The first ``config.twins`` twins' own free space ``[B, K, H, W]`` (``seen_added``, a
    joint change network)."""
    if x.twin_free is None:
        why = f"with seen_added {config.seen_added}" if config.seen_added else "(a joint network)"
        raise ValueError(
            f"evidence {config.kind!r} {why} reads the map twins' own free space: pass "
            "EvidenceInputs.twin_free (stack_twins(..., free=True).free)"
        )
    want = (x.images.shape[0], config.twins, *x.images.shape[-2:])
    free = x.twin_free
    if (
        free.ndim != 4
        or free.shape[0] != want[0]
        or free.shape[1] < config.twins
        or free.shape[2:] != x.images.shape[-2:]
    ):
        raise ValueError(f"twin free space {list(free.shape)} does not match {list(want)}")
    return free[:, : config.twins]


def _twins(x: EvidenceInputs) -> torch.Tensor:
    """The nearest twin ``[B, C, H, W]`` (what the query-based kinds ask about)."""
    return _views(x)[:, 0]


def _fused(x: EvidenceInputs, values: torch.Tensor) -> torch.Tensor:
    h, w = x.images.shape[-2:]
    return mean_fusion(x.windows, values, torch.ones_like(values), x.mode, h, w)


def failure(x: EvidenceInputs, config: EvidenceConfig, fusion: FusionConfig) -> Evidence:
    live = ask(x)
    h, w = x.images.shape[-2:]
    return Evidence(fuse(live, h, w, fusion), query_values(live, fusion)[0], live)


def neg_log_p(results: QueryResults) -> torch.Tensor:
    return -torch.log(results.target_prob.clamp_min(1e-12))


def twin_failure(x: EvidenceInputs, config: EvidenceConfig, fusion: FusionConfig) -> Evidence:
    live, twin = ask(x), ask(x, "twin")
    values = neg_log_p(live) - neg_log_p(twin)
    return Evidence(_fused(x, values), values, live, twin)


def js_divergence(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Jensen-Shannon divergence [nats] between PDVs ``[..., P]`` (0 = same answer, <= ln 2)."""
    m = 0.5 * (p + q)

    def kl(a: torch.Tensor) -> torch.Tensor:
        return (a * (torch.log(a.clamp_min(1e-12)) - torch.log(m.clamp_min(1e-12)))).sum(-1)

    return (0.5 * kl(p) + 0.5 * kl(q)).clamp_min(0.0)


def twin_answers(x: EvidenceInputs, config: EvidenceConfig, fusion: FusionConfig) -> Evidence:
    live, twin = ask(x), ask(x, "twin")
    if live.pdv is None or twin.pdv is None:
        raise ValueError("twin-answers compares whole answers: replayed answers need their PDVs")
    values = js_divergence(live.pdv, twin.pdv).float()
    return Evidence(_fused(x, values), values, live, twin)


def feature_distance(a: torch.Tensor, b: torch.Tensor, tolerance: int = 0) -> torch.Tensor:
    """float32 ``[B, h, w]``: per feature cell, the squared distance of the unit feature vectors
    of ``a`` and ``b`` (``[B, C, h, w]``, in ``[0, 4]``), each side matched to its best cell of
    the other within ``tolerance`` cells (Chebyshev), the larger of the two sides."""
    a, b = F.normalize(a.float(), dim=1), F.normalize(b.float(), dim=1)
    if tolerance == 0:
        return (a - b).pow(2).sum(1)
    h, w = a.shape[-2:]
    t = tolerance

    def best(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        pad = F.pad(v, (t, t, t, t))
        shifts = [
            (u - pad[..., i : i + h, j : j + w]).pow(2).sum(1)
            for i in range(2 * t + 1)
            for j in range(2 * t + 1)
        ]
        return torch.stack(shifts).amin(0)

    return torch.maximum(best(a, b), best(b, a))


def twin_features(x: EvidenceInputs, config: EvidenceConfig, fusion: FusionConfig) -> Evidence:
    loc = x.localizer
    if not isinstance(loc, FeatureLocalizer):
        raise ValueError(f"{type(loc).__name__} shows no feature maps (needs feature_maps)")
    levels = len(loc.feature_maps(x.images[:1]))
    if config.level >= levels:
        raise ValueError(f"feature level {config.level}: the localizer has {levels} levels")
    return twin_distance(x, config, lambda images: loc.feature_maps(images)[config.level])


def twin_distance(
    x: EvidenceInputs, config: EvidenceConfig, features: Callable[[torch.Tensor], torch.Tensor]
) -> Evidence:
    """Features ``[B, D, h, w]`` of the live images against those of their ``config.twins``
    map twins: per cell the smallest :func:`feature_distance` over the twins, upsampled to
    pixels; a window's value its mean over the ``config.region`` pixels (module docstring)."""
    views = twin_views(x, config)
    a = features(x.images)
    cell_m = x.resolution_m * x.images.shape[-2] / a.shape[-2]
    tolerance = int(config.tolerance_m // cell_m + 1e-9)
    d = torch.stack(
        [feature_distance(a, features(views[:, k]), tolerance) for k in range(config.twins)]
    ).amin(0)  # what any of the map's views shows is no change
    return twin_scores(x, config, d)


def twin_views(x: EvidenceInputs, config: EvidenceConfig) -> torch.Tensor:
    """The ``config.twins`` map views ``[B, K, C, H, W]`` the twin kinds compare with."""
    views = _views(x)
    if views.shape[1] < config.twins:
        raise ValueError(f"{config.kind} compares {config.twins} twins, {views.shape[1]} given")
    return views[:, : config.twins]


def twin_scores(x: EvidenceInputs, config: EvidenceConfig, d: torch.Tensor) -> Evidence:
    """Cell change scores ``d`` ``[B, h, w]`` of the live images against their map twins,
    upsampled to pixels, with the seen-through evidence fused in; a window's value its mean
    over the ``config.region`` pixels (module docstring)."""
    views = twin_views(x, config)
    h, w = x.images.shape[-2:]
    maps = F.interpolate(d[:, None], size=(h, w), mode="bilinear", align_corners=False)[:, 0]
    if config.seen_through > 0:  # what the live sensor saw through where the map stood
        from diagnosis.evidence.visibility import fuse_seen_through, removed_evidence

        if reads_live_free(config) and x.live_free is None:
            raise ValueError(
                f"evidence live_views {config.live_views} reads the live session's nearby "
                "scans' free space: give EvidenceInputs.live_free (live_seen_free)"
            )
        free = x.live_free if reads_live_free(config) else None
        removed = removed_evidence(
            x.images, views, x.resolution_m, reach_m=config.seen_reach_m, free=free
        )
        maps = fuse_seen_through(maps, removed, config.seen_through)
    if config.seen_added > 0:  # live-occupied where the map's own sensors saw through
        from diagnosis.evidence.visibility import added_evidence, fuse_seen_through

        maps = fuse_seen_through(
            maps, added_evidence(x.images, _free(x, config)), config.seen_added
        )
    if config.region == "all":
        return Evidence(maps.float(), region_means(maps, x.windows, x.mode), None)
    occupied = ((x.images.amax(1) > 0) | (views.amax(dim=(1, 2)) > 0)).float()
    total = region_means(maps * occupied, x.windows, x.mode)
    share = region_means(occupied, x.windows, x.mode)
    values = torch.where(share > 0, total / share.clamp_min(1e-9), torch.zeros_like(total))
    return Evidence(maps.float(), values, None)


def learned(x: EvidenceInputs, config: EvidenceConfig, fusion: FusionConfig) -> Evidence:
    from diagnosis.evidence.learned import learned_evidence

    return learned_evidence(x, config, fusion)


EvidenceKind = Callable[[EvidenceInputs, EvidenceConfig, FusionConfig], Evidence]

#: kind name -> function (module docstring). A new kind is one entry.
EVIDENCE: dict[str, EvidenceKind] = {
    "failure": failure,
    "twin-failure": twin_failure,
    "twin-answers": twin_answers,
    "twin-features": twin_features,
    "learned": learned,
}


def gather_evidence(
    inputs: EvidenceInputs, config: EvidenceConfig, fusion: FusionConfig
) -> Evidence:
    """The change maps and window values of ``config.kind`` for these inputs."""
    return EVIDENCE[config.kind](inputs, config, fusion)
