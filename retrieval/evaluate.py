"""Retrieval recall@N at distance thresholds, always reported with its protocol.

Seed 002 (Fig. 5): recall@N = the fraction of queries with at least one of their ``N``
closest database candidates within ``r`` metres of the query's true position; N = 1..25,
r = 2, 5, 10, 25 m here (DESIGN, "Ground truth and scoring"). Published recalls are hard to
compare because the protocol is rarely stated, so every :class:`RecallResult` carries a
:class:`RecallProtocol` and every table prints it:

* the positive radius;
* whether queries with no database item within the radius count in the denominator (they
  can never be right), and how many there are per radius;
* the exclusion window: database items a query may neither retrieve nor count as positives.
  When query and database come from the *same session*, items of the query's own traversal
  are excluded (otherwise its neighbouring frames answer it trivially); across sessions
  nothing is excluded (:func:`default_exclusion`).

Monotonicity: recall@N never falls with N. With a fixed denominator
(``count_queries_without_positive=True``) it never falls with the radius either; leaving
no-positive queries out makes the denominator grow with the radius, and a query that gains
its first positive at a larger radius but misses can then lower the recall there.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from toolkit.core.io import atomic_path

DEFAULT_RADII_M = (2.0, 5.0, 10.0, 25.0)


@dataclass(frozen=True)
class Exclusion:
    """Database items each query must ignore: same group (e.g. traversal) and/or within
    ``window_s`` of its stamp.

    Attributes:
        description: one line printed with every table.
        query_groups, db_groups: int ``[Q]``, ``[D]`` (e.g. traversal ids), or None.
        query_stamps_us, db_stamps_us: int ``[Q]``, ``[D]`` microseconds, or None.
        window_s: exclude items within this many seconds (with the stamps).
    """

    description: str = "none"
    query_groups: np.ndarray | None = None
    db_groups: np.ndarray | None = None
    query_stamps_us: np.ndarray | None = None
    db_stamps_us: np.ndarray | None = None
    window_s: float = 0.0

    @classmethod
    def same_traversal(cls, query_traversals: np.ndarray, db_traversals: np.ndarray) -> Exclusion:
        return cls(
            "database items of the query's own traversal excluded",
            query_groups=np.asarray(query_traversals),
            db_groups=np.asarray(db_traversals),
        )

    @classmethod
    def time_window(
        cls, query_stamps_us: np.ndarray, db_stamps_us: np.ndarray, window_s: float
    ) -> Exclusion:
        return cls(
            f"database items within {window_s:g} s of the query excluded",
            query_stamps_us=np.asarray(query_stamps_us, dtype=np.int64),
            db_stamps_us=np.asarray(db_stamps_us, dtype=np.int64),
            window_s=window_s,
        )

    def excluded(self, rows: np.ndarray, items: np.ndarray) -> np.ndarray:
        """bool, shaped like ``items``: database ``items`` excluded for queries ``rows``.

        Args:
            rows: int ``[B]`` query positions; items: int ``[B, M]`` database positions
                (-1 = none; never excluded).
        """
        out = np.zeros(items.shape, dtype=bool)
        safe = items.clip(0)
        if self.query_groups is not None and self.db_groups is not None:
            out |= self.db_groups[safe] == self.query_groups[rows][:, None]
        if self.query_stamps_us is not None and self.db_stamps_us is not None:
            gap = np.abs(self.db_stamps_us[safe] - self.query_stamps_us[rows][:, None])
            out |= gap <= self.window_s * 1e6
        return out & (items >= 0)


def default_exclusion(
    query_session: str,
    query_traversals: np.ndarray,
    db_sessions: Sequence[str],
    db_traversals: np.ndarray,
) -> Exclusion:
    """Same session: the query's own traversal is excluded; different sessions: nothing.

    Args:
        db_sessions: the session name of each database item ``[D]``.
    """
    same = np.asarray(db_sessions, dtype=str) == query_session
    if not same.any():
        return Exclusion(f"none (queries from {query_session}, database from other sessions)")
    # Traversal ids only mean something inside one session: items of other sessions get a
    # group no query traversal has.
    groups = np.where(same, np.asarray(db_traversals), -(2**62))
    return Exclusion.same_traversal(np.asarray(query_traversals), groups)


@dataclass(frozen=True)
class RecallProtocol:
    """How a recall was counted (printed with every table)."""

    radii_m: tuple[float, ...]
    n_max: int
    count_queries_without_positive: bool
    queries: int
    without_positive: tuple[int, ...]
    exclusion: str
    retrieved_per_query: int

    def lines(self) -> list[str]:
        counted = "counted (as misses)" if self.count_queries_without_positive else "left out"
        missing = ", ".join(f"{n} at {r:g} m" for r, n in zip(self.radii_m, self.without_positive))
        return [
            f"positive: a retrieved database item within the radius ({', '.join(f'{r:g}' for r in self.radii_m)} m) of the query",
            f"queries: {self.queries}; without any database item within the radius: {missing}; "
            f"those are {counted} in the denominator",
            f"exclusion: {self.exclusion}",
            f"candidates: {self.retrieved_per_query} retrieved per query, recall@1..{self.n_max}",
        ]


@dataclass(frozen=True)
class RecallResult:
    """recall@N per radius: ``values[i, N - 1]`` is recall@N at ``protocol.radii_m[i]``."""

    name: str
    values: np.ndarray
    protocol: RecallProtocol

    @property
    def recall(self) -> dict[float, dict[int, float]]:
        """``recall[r][N]`` for radius ``r`` (m) and ``N = 1 .. n_max``."""
        return {
            r: {n + 1: float(v) for n, v in enumerate(row)}
            for r, row in zip(self.protocol.radii_m, self.values)
        }

    def at(self, radius_m: float, n: int) -> float:
        return self.recall[float(radius_m)][n]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: name, recall[r][N], and the protocol."""
        p = self.protocol
        return {
            "name": self.name,
            "recall": {f"{r:g}": list(map(float, row)) for r, row in zip(p.radii_m, self.values)},
            "protocol": {
                "radii_m": list(p.radii_m),
                "n_max": p.n_max,
                "count_queries_without_positive": p.count_queries_without_positive,
                "queries": p.queries,
                "without_positive": list(p.without_positive),
                "exclusion": p.exclusion,
                "retrieved_per_query": p.retrieved_per_query,
            },
        }


def _compact(retrieved: np.ndarray, drop: np.ndarray) -> np.ndarray:
    """Remove ``drop`` entries from each row, keeping the order; pad the end with -1."""
    kept = np.where(drop, -1, retrieved)
    order = np.argsort(kept < 0, axis=1, kind="stable")
    return np.take_along_axis(kept, order, axis=1)


def _nearest_allowed(
    query_xy: np.ndarray, db_xy: np.ndarray, exclusion: Exclusion, chunk_cells: int = 4_000_000
) -> np.ndarray:
    """Distance ``[Q]`` (m) from each query to its nearest non-excluded database item."""
    q, d = len(query_xy), len(db_xy)
    out = np.full(q, np.inf)
    step = max(1, chunk_cells // max(d, 1))
    all_items = np.arange(d)
    for s in range(0, q, step):
        rows = np.arange(s, min(q, s + step))
        dist = np.linalg.norm(query_xy[rows, None, :] - db_xy[None, :, :], axis=2)
        items = np.broadcast_to(all_items, dist.shape)
        dist[exclusion.excluded(rows, items)] = np.inf
        out[rows] = dist.min(axis=1) if d else np.inf
    return out


def recall_at_n(
    query_xy: np.ndarray,
    retrieved: np.ndarray,
    db_xy: np.ndarray,
    radii_m: Sequence[float] = DEFAULT_RADII_M,
    n_max: int = 25,
    count_queries_without_positive: bool = False,
    exclusion: Exclusion | None = None,
    *,
    name: str = "",
) -> RecallResult:
    """recall@N, N = 1..``n_max``, at each radius (module docstring for the protocol).

    Args:
        query_xy: float ``[Q, 2]`` true query positions (m).
        retrieved: int ``[Q, M]`` database positions, best first (-1 = none). Excluded items
            are dropped and the rest move up, so retrieve a few more than ``n_max`` when an
            exclusion applies; ``M < n_max`` counts the missing ranks as misses.
        db_xy: float ``[D, 2]`` database positions (m).
        radii_m: positive radii.
        count_queries_without_positive: keep queries with no (non-excluded) database item
            within the radius in the denominator.
        exclusion: database items each query ignores (default: none).
    Returns:
        recall per radius and N; NaN where no query is counted.
    """
    query_xy = np.asarray(query_xy, dtype=np.float64).reshape(-1, 2)
    db_xy = np.asarray(db_xy, dtype=np.float64).reshape(-1, 2)
    retrieved = np.asarray(retrieved, dtype=np.int64)
    radii = tuple(float(r) for r in radii_m)
    exclusion = exclusion or Exclusion()
    q = len(query_xy)
    if retrieved.ndim != 2 or len(retrieved) != q:
        raise ValueError(f"retrieved must be [{q}, M] for {q} queries, got {retrieved.shape}")
    if n_max < 1:
        raise ValueError(f"n_max must be >= 1, got {n_max}")
    if not radii or min(radii) <= 0 or list(radii) != sorted(radii):
        raise ValueError(f"radii_m must be positive and increasing, got {radii}")
    if retrieved.size and (retrieved.max() >= len(db_xy) or retrieved.min() < -1):
        raise ValueError(f"retrieved holds positions outside the database of {len(db_xy)}")

    ranked = _compact(retrieved, exclusion.excluded(np.arange(q), retrieved))[:, :n_max]
    if ranked.shape[1] < n_max:
        pad = np.full((q, n_max - ranked.shape[1]), -1, dtype=np.int64)
        ranked = np.concatenate([ranked, pad], axis=1)
    dist = np.linalg.norm(db_xy[ranked.clip(0)] - query_xy[:, None, :], axis=2)
    dist[ranked < 0] = np.inf
    nearest = _nearest_allowed(query_xy, db_xy, exclusion)

    values = np.full((len(radii), n_max), np.nan)
    without = []
    for i, r in enumerate(radii):
        hit_by = np.cumsum(dist <= r, axis=1) > 0  # [Q, n_max]: a hit within the top N
        counted = np.ones(q, bool) if count_queries_without_positive else nearest <= r
        without.append(int((nearest > r).sum()))
        if counted.any():
            values[i] = hit_by[counted].mean(axis=0)
    protocol = RecallProtocol(
        radii,
        n_max,
        count_queries_without_positive,
        q,
        tuple(without),
        exclusion.description,
        int(retrieved.shape[1]),
    )
    return RecallResult(name, values, protocol)


def render_recall_table(results: Sequence[RecallResult], ns: Sequence[int] = (1, 5, 10, 25)) -> str:
    """Text table: one row per method, recall@N (%) per radius, then each protocol."""
    if not results:
        return "(no results)"
    radii = results[0].protocol.radii_m
    width = max(8, *(len(r.name) for r in results))
    shown = [n for n in ns if n <= results[0].protocol.n_max]
    head1 = " " * width + "".join(
        f" | {'r = ' + format(r, 'g') + ' m':^{7 * len(shown)}}" for r in radii
    )
    head2 = f"{'method':<{width}}" + "".join(
        " | " + "".join(f"{'@' + str(n):>7}" for n in shown) for _ in radii
    )
    lines = [head1, head2, "-" * len(head2)]
    for res in results:
        if res.protocol.radii_m != radii:
            raise ValueError(f"{res.name}: radii {res.protocol.radii_m} differ from {radii}")
        cells = "".join(
            " | " + "".join(f"{100 * res.values[i, n - 1]:>7.1f}" for n in shown)
            for i in range(len(radii))
        )
        lines.append(f"{res.name:<{width}}{cells}")
    protocols: dict[tuple[str, ...], list[str]] = {}
    for res in results:
        protocols.setdefault(tuple(res.protocol.lines()), []).append(res.name)
    for text, names in protocols.items():
        who = "" if len(protocols) == 1 else f" ({', '.join(names)})"
        lines.append(f"protocol{who}:")
        lines.extend(f"  {line}" for line in text)
    return "\n".join(lines)


def plot_recall_curves(results: Sequence[RecallResult], path: str | Path | None = None) -> Any:
    """recall@N vs N, one panel per radius, one line per method; saved as PNG if ``path``.

    Returns the matplotlib ``Figure`` (no pyplot state is touched).
    """
    from matplotlib.figure import Figure

    if not results:
        raise ValueError("no results to plot")
    radii = results[0].protocol.radii_m
    fig = Figure(figsize=(3.2 * len(radii), 3.2), layout="constrained")
    axes = fig.subplots(1, len(radii), sharey=True, squeeze=False)[0]
    for ax, (i, r) in zip(axes, enumerate(radii)):
        for res in results:
            n = np.arange(1, res.protocol.n_max + 1)
            ax.plot(n, 100 * res.values[i], marker=".", label=res.name)
        ax.set_title(f"r = {r:g} m")
        ax.set_xlabel("N")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("recall@N [%]")
    axes[0].set_ylim(0, 100)
    axes[-1].legend(loc="lower right", fontsize="small")
    p = results[0].protocol
    fig.suptitle(
        f"{p.queries} queries; no-positive queries "
        f"{'counted' if p.count_queries_without_positive else 'left out'}; "
        f"exclusion: {p.exclusion}",
        fontsize="small",
    )
    if path is not None:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=120)
    return fig
