"""Domain-shift localization with relevance feedback (seed 000, II-C and II-D).

``M = 24`` fixed RoI candidates per live image (:func:`toolkit.image.masks.roi_layout`), queried in
``keep`` mode, so ``M x N`` candidates for ``N`` live images. A *strategy* picks the next
candidate from the answers so far, within a budget (default 10% of the candidates). A query
is *successful* (it found a shift) when the ground-truth rank exceeds the threshold: 1, or the
running average rank for ``RANK>AVG``. Strategies (seed 000, Sec. III):

* ``FULL``: every candidate (no budget). ``RANDOM``: uniform over unvisited candidates.
* ``RANK>1`` / ``RANK>AVG``: after a success, the next RoI comes from the same image, once.
* ``RANK>1 CHAIN``: keeps drawing from the same image while the queries succeed.
* ``RANK>1 CHAIN SPATIAL``: as CHAIN, picking the unvisited RoI whose centre is nearest the
  previous one.

Each strategy is one function of the state in :data:`STRATEGIES`; a new one is one entry.
Any evidence kind of :mod:`diagnosis.evidence.registry` can be used (``DSLConfig.evidence``; seed 000's
``failure`` by default). The pixel maps fuse the queries made (:mod:`diagnosis.change.fusion`); with
``twin-features`` a visited RoI shows its per-pixel feature contrast with the map twin (and
costs no localizer query). Pixels never queried get the prior (no evidence of change).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from diagnosis.change.fusion import FusionConfig, coverage_sums, fuse, mean_fusion
from diagnosis.evidence.engine import QueryResults
from diagnosis.evidence.registry import (
    Evidence,
    EvidenceConfig,
    EvidenceInputs,
    gather_evidence,
    unread_settings,
)
from diagnosis.localizer.protocol import Localizer
from toolkit.core.config import FieldError, check_fields, param
from toolkit.core.errors import ConfigError
from toolkit.image.masks import roi_layout


@dataclass(frozen=True)
class DSLConfig:
    strategy: str = param(
        "RANK>1 CHAIN SPATIAL",
        "relevance-feedback strategy: FULL (every candidate), RANDOM, RANK>1 or RANK>AVG (after "
        "a success, one more RoI of that image), RANK>1 CHAIN (CHAIN: more while they succeed), "
        "RANK>1 CHAIN SPATIAL (CHAIN SPATIAL: the nearest RoI next); any case, spaces, dashes "
        "or underscores",
    )
    query_fraction: float = param(
        0.1, "fraction of the M x N RoI candidates to query (seed 000's budget: 10%)", "(0, 1]",
        was=("budget",),
    )  # fmt: skip
    seed: int = param(0, "seed of the strategies' random draws", ">= 0")
    fusion: FusionConfig = field(default_factory=FusionConfig)
    evidence: EvidenceConfig = field(default_factory=lambda: EvidenceConfig(kind="failure"))

    def __post_init__(self) -> None:
        check_fields(self)
        object.__setattr__(self, "strategy", strategy_name(self.strategy))


#: Short names (the README's, seed 000's figure legends) -> strategy.
STRATEGY_ALIASES = {"CHAIN": "RANK>1 CHAIN", "CHAIN SPATIAL": "RANK>1 CHAIN SPATIAL"}


def strategy_name(text: str) -> str:
    """The strategy ``text`` names, in any case, words separated by spaces, dashes or
    underscores (``rank>1-chain``, ``chain_spatial``); :class:`ConfigError` naming the valid
    ones otherwise."""
    words = " ".join(re.split(r"[\s_-]+", str(text).strip().upper()))
    name = STRATEGY_ALIASES.get(words, words)
    if name not in STRATEGIES:
        raise FieldError(
            "DSLConfig", "strategy",
            f"must be one of {', '.join(STRATEGIES)} (or CHAIN, CHAIN SPATIAL) (got {text!r})",
        )  # fmt: skip
    return name


def unused_settings(config: DSLConfig) -> dict[str, str]:
    """The settings ``config`` does not read: dotted field path -> what reads it
    (``mapdiag detect`` refuses such a flag when it is given)."""
    unused: dict[str, str] = {}
    if config.strategy == "FULL":
        unused["query_fraction"] = unused["seed"] = (
            "every strategy but FULL (which queries every candidate)"
        )
    return unused | unread_settings(config.evidence)


@dataclass
class DSLState:
    """What a strategy sees: the candidates, what was visited and the answers so far."""

    visited: np.ndarray  # bool [N, M]
    centers: np.ndarray  # float [M, 2] RoI centres (pixels)
    rng: np.random.Generator
    images: list[int] = field(default_factory=list)  # per query made: image
    rois: list[int] = field(default_factory=list)  # per query made: RoI
    ranks: list[int] = field(default_factory=list)  # per query made: rank of the true place
    followed: list[bool] = field(default_factory=list)  # per query: drawn as a follow-up
    values: list[float] = field(default_factory=list)  # per query made: its evidence
    kind: str = "failure"  # the evidence kind (diagnosis.evidence.registry)

    def success(self, threshold: str = "1") -> bool:
        """Whether the last query found a shift: for ``failure`` evidence (seed 000) its rank
        exceeds 1 (``"1"``) or the running mean rank (``"avg"``); for the other kinds, whose
        values have no fixed "localized" level, its evidence exceeds the running mean."""
        if self.kind != "failure":
            return bool(self.values) and self.values[-1] > float(np.mean(self.values))
        if not self.ranks:
            return False
        if threshold == "avg":
            return self.ranks[-1] > float(np.mean(self.ranks))
        return self.ranks[-1] > 1

    def random_candidate(self) -> tuple[int, int, bool]:
        free = np.flatnonzero(~self.visited.ravel())
        pick = int(free[self.rng.integers(len(free))])
        return pick // self.visited.shape[1], pick % self.visited.shape[1], False

    def in_image(self, image: int, nearest_to: int | None = None) -> tuple[int, int, bool]:
        """An unvisited RoI of ``image`` (random, or nearest a RoI); random anywhere if none."""
        free = np.flatnonzero(~self.visited[image])
        if len(free) == 0:
            return self.random_candidate()
        if nearest_to is None:
            return image, int(free[self.rng.integers(len(free))]), True
        dist = np.linalg.norm(self.centers[free] - self.centers[nearest_to], axis=1)
        return image, int(free[np.argmin(dist)]), True


Strategy = Callable[[DSLState], tuple[int, int, bool]]


def _random(state: DSLState) -> tuple[int, int, bool]:
    return state.random_candidate()


def _follow_once(threshold: str) -> Strategy:
    def strategy(state: DSLState) -> tuple[int, int, bool]:
        if state.success(threshold) and not state.followed[-1]:
            return state.in_image(state.images[-1])
        return state.random_candidate()

    return strategy


def _chain(spatial: bool) -> Strategy:
    def strategy(state: DSLState) -> tuple[int, int, bool]:
        if state.success("1"):
            return state.in_image(state.images[-1], state.rois[-1] if spatial else None)
        return state.random_candidate()

    return strategy


#: Strategy name -> next-candidate function (``FULL`` is handled as "every candidate").
STRATEGIES: dict[str, Strategy | None] = {
    "FULL": None,
    "RANDOM": _random,
    "RANK>1": _follow_once("1"),
    "RANK>AVG": _follow_once("avg"),
    "RANK>1 CHAIN": _chain(spatial=False),
    "RANK>1 CHAIN SPATIAL": _chain(spatial=True),
}


@dataclass
class DSLResult:
    """Pixel maps and the queries that made them.

    Attributes:
        maps: float32 ``[N, H, W]`` (higher = domain shift / change).
        queries: ``N x 24`` results (entries of RoIs never queried are placeholders).
        active: bool ``[N, 24]`` which candidates were queried.
        order: int64 ``[Q, 2]`` (image, RoI) in query order.
        values: float32 ``[N, 24]`` each candidate's evidence (0 where not queried).
        calls_per_candidate: localizer queries one candidate costs (1; 2 for evidence that
            also asks about the map twin; 0 for ``twin-features``, which asks none).
    """

    maps: torch.Tensor
    queries: QueryResults
    active: torch.Tensor
    order: np.ndarray
    values: torch.Tensor | None = None
    calls_per_candidate: int = 1

    @property
    def n_queries(self) -> int:
        """Candidates queried (the budget counts these)."""
        return len(self.order)

    @property
    def localizer_calls(self) -> int:
        return self.n_queries * self.calls_per_candidate


def query_budget(n_images: int, n_rois: int, query_fraction: float) -> int:
    """Queries a query fraction buys; :class:`ConfigError` when it buys none (a user's value)."""
    total = n_images * n_rois
    count = round(query_fraction * total)
    if count < 1:
        raise ConfigError(
            f"DSL query fraction {query_fraction:g} of {n_images} images x {n_rois} RoI candidates is no query "
            f"at all; the smallest query fraction for {n_images} image(s) is {1 / total:.2g}"
        )
    return count


def _calls(evidence: EvidenceConfig) -> int:
    return 0 if evidence.kind == "twin-features" else (2 if evidence.needs_twin else 1)


def run_dsl(
    localizer: Localizer,
    images: torch.Tensor,
    targets: np.ndarray | torch.Tensor,
    config: DSLConfig | None = None,
    *,
    answers: QueryResults | dict[str, QueryResults] | None = None,
    twins: torch.Tensor | None = None,
    resolution_m: float = 1.0,
    twin_free: torch.Tensor | None = None,
    live_free: torch.Tensor | None = None,
) -> DSLResult:
    """Relevance-feedback diagnosis of live images ``[N, C, H, W]`` with places ``[N]``.

    ``answers``: the ``N x 24`` answers of a ``FULL`` run on the same images (live, or a dict
    with ``"live"`` and ``"twin"``), replayed instead of querying again. A query's answer does
    not depend on when it is asked, so replaying gives exactly the maps and query counts of a
    live run; budget curves over many strategies use it to pay for the queries once.
    ``twins``: the map twins ``[N, C, H, W]`` for twin evidence (:mod:`diagnosis.evidence.registry`);
    ``twin_free``: their own free space ``[N, K, H, W]`` (``Twins.free``, read by ``seen_added``);
    ``live_free``: the live sensors' ``[N, H, W]`` (read by ``live_views``).
    """
    config = config or DSLConfig()
    n, _, h, w = images.shape
    rois = roi_layout(h, w)
    m = len(rois)
    targets_t = torch.as_tensor(
        np.asarray(targets.cpu() if isinstance(targets, torch.Tensor) else targets)
    )
    windows = rois[None].expand(n, -1, -1).clone()
    replay = {"live": answers} if isinstance(answers, QueryResults) else answers
    if replay is not None and tuple(replay["live"].ranks.shape) != (n, m):
        raise ValueError(
            f"replayed answers must be [{n}, {m}], got {list(replay['live'].ranks.shape)}"
        )
    kind = config.evidence

    def evidence(sel: slice, win: torch.Tensor, known: dict[str, QueryResults] | None) -> Evidence:
        inputs = EvidenceInputs(
            localizer, images[sel], targets_t[sel], win, "keep",
            None if twins is None else twins[sel], resolution_m, answers=known,
            twin_free=None if twin_free is None else twin_free[sel],
            live_free=None if live_free is None else live_free[sel],
        )  # fmt: skip
        return gather_evidence(inputs, kind, config.fusion)

    strategy = STRATEGIES[config.strategy]
    upfront = strategy is None or replay is not None or kind.kind == "twin-features"
    whole = evidence(slice(0, n), windows, replay) if upfront else None
    ranks = torch.ones(n, m, dtype=torch.int64)
    ent = torch.zeros(n, m)
    prob = torch.ones(n, m)
    values = torch.zeros(n, m)
    active = torch.zeros(n, m, dtype=torch.bool)
    if strategy is None:
        assert whole is not None
        if whole.queries is not None:
            ranks, ent, prob = whole.queries.ranks, whole.queries.entropy, whole.queries.target_prob
        values = whole.values
        active[:] = True
        order = np.stack(np.meshgrid(np.arange(n), np.arange(m), indexing="ij"), -1).reshape(-1, 2)
    else:
        count = query_budget(n, m, config.query_fraction)
        centers = (rois[:, :2] + rois[:, 2:] / 2).numpy().astype(np.float64)
        state = DSLState(np.zeros((n, m), bool), centers, np.random.default_rng(config.seed))
        state.kind = kind.kind
        for _ in range(count):
            i, r, followed = strategy(state)
            if whole is not None:
                ev, col = whole, (i, r)
            else:
                ev, col = evidence(slice(i, i + 1), rois[r : r + 1][None], None), (0, 0)
            q = ev.queries
            rank = int(q.ranks[col]) if q is not None else 0
            state.visited[i, r] = True
            state.images.append(i)
            state.rois.append(r)
            state.ranks.append(rank)
            state.values.append(float(ev.values[col]))
            state.followed.append(followed)
            if q is not None:
                ranks[i, r], ent[i, r], prob[i, r] = (
                    q.ranks[col],
                    q.entropy[col],
                    q.target_prob[col],
                )
            values[i, r] = ev.values[col]
            active[i, r] = True
        order = np.stack([state.images, state.rois], axis=1)
    queries = QueryResults(ranks, ent, prob, windows, "keep")
    if kind.kind == "failure":
        maps = fuse(queries, h, w, config.fusion, active=active)
    elif kind.kind == "twin-features" and whole is not None:
        # a visited RoI shows its per-pixel feature contrast; the rest keeps the prior (0)
        covered = coverage_sums(windows, active.float(), "keep", h, w) > 0.5
        maps = whole.maps * covered
    else:
        maps = mean_fusion(windows, values, active.float(), "keep", h, w)
    return DSLResult(maps, queries, active, order.astype(np.int64), values.float(), _calls(kind))
