"""How a query traversal differs from the map season's: reversed, partial, on the footpath.

Why: NCLT's sessions do not repeat one drive. The Segway takes other routes, in either
direction, on roads and on footpaths metres apart; a benchmark where every traversal drives
the same route the same way, a metre or two apart, puts Scan Context at its ceiling (issue 17:
96-100% R@1 at 5 m) and cannot tell a good descriptor from a lucky one. Each query traversal
therefore draws a :class:`Variant` (``SimConfig.query_reverse``, ``query_route_share``,
``query_footpath``):

- *reversed*: it drives the route from its end to its start, so every place is seen turned by
  ~180 deg (a junction entered from the other side);
- *partial and shifted*: it covers a contiguous share of the route starting anywhere along it,
  so it begins and ends at other places than the map season's drives;
- *footpath*: it walks the sidewalk ``footpath_offset_m`` beyond the kerb instead of the road,
  several metres from every map traversal; around a corner it follows the sidewalk's corner
  (the mitred offset of the route's polyline, rounded like the road), not a fold of the offset
  centre line.

Map-season traversals never vary (what a localizer is trained and indexed on stays as before;
only the held-out last one is swapped off the edge of the road, so that the training traversals
span it and a footpath query has map scans within 5 m), and a configuration without variants
draws nothing from the planning generator, so old worlds are unchanged bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.sim.config import SimConfig


@dataclass(frozen=True)
class Variant:
    """One query traversal's departure from the map season's drive.

    Attributes:
        reverse: driven from the route's end to its start.
        start, stop: the share of the route covered, as fractions of its length
            (``0 <= start < stop <= 1``, in the route's own direction).
        footpath: on the sidewalk instead of the road (the side is the sign of the offset).
    """

    reverse: bool = False
    start: float = 0.0
    stop: float = 1.0
    footpath: bool = False

    @property
    def plain(self) -> bool:
        """True when the traversal drives the whole route forward on the road."""
        return not self.reverse and not self.footpath and self.start == 0.0 and self.stop == 1.0


def has_variants(cfg: SimConfig) -> bool:
    """Whether ``cfg`` asks for any query-traversal variant."""
    return cfg.query_reverse > 0 or cfg.query_footpath > 0 or min(cfg.query_route_share) < 1.0


def _chosen(share: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """bool ``[n]``: exactly ``round(share * n)`` of ``n`` traversals, chosen at random."""
    out = np.zeros(n, dtype=bool)
    out[rng.permutation(n)[: round(share * n)]] = True
    return out


def draw_variants(cfg: SimConfig, n: int, rng: np.random.Generator) -> list[Variant]:
    """The variants of one query season's ``n`` traversals.

    ``round(query_reverse * n)`` of them are reversed and ``round(query_footpath * n)`` walk
    the footpath, each set drawn independently; every traversal's share of the route is drawn
    from ``U[query_route_share]`` and its start uniformly along what is left.
    """
    reverse = _chosen(cfg.query_reverse, n, rng)
    footpath = _chosen(cfg.query_footpath, n, rng)
    lo, hi = cfg.query_route_share
    out = []
    for k in range(n):
        share = float(rng.uniform(lo, hi)) if hi > lo else float(hi)
        start = float(rng.uniform(0.0, 1.0 - share)) if share < 1.0 else 0.0
        stop = 1.0 if share >= 1.0 else start + share
        out.append(Variant(bool(reverse[k]), start, stop, bool(footpath[k])))
    return out


def route_polyline(nodes: np.ndarray, route_nodes: tuple, centre_end: np.ndarray) -> np.ndarray:
    """The route's corner points ``[K, 2]``: its intersections, then where it was cut."""
    return np.array([nodes[n] for n in route_nodes[:-1]] + [centre_end], dtype=np.float64)


def offset_polyline(points: np.ndarray, offset_m: float) -> np.ndarray:
    """The polyline ``offset_m`` to the left of ``points [K, 2]`` (mitred corners).

    Each segment moves along its left normal; consecutive moved segments meet at
    ``p + offset (n_a + n_b) / (1 + d_a . d_b)`` (d unit directions, n left normals), the
    corner of a sidewalk that runs parallel to both roads.
    """
    d = np.diff(points, axis=0)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    out = points.copy()
    out[0] += offset_m * n[0]
    out[-1] += offset_m * n[-1]
    cos = np.einsum("ij,ij->i", d[:-1], d[1:])
    out[1:-1] += offset_m * (n[:-1] + n[1:]) / (1.0 + cos)[:, None]
    return out


def cut(path: np.ndarray, u: np.ndarray, length_m: float, variant: Variant) -> np.ndarray:
    """Indices of the samples of a traversal's line (route arc ``u [M]``, in route order)
    that lie in ``variant``'s share of the route, in driving order (reversed if it is)."""
    reach = np.maximum.accumulate(u)
    a = int(np.searchsorted(reach, variant.start * length_m, side="left"))
    b = int(np.searchsorted(reach, variant.stop * length_m, side="right"))
    index = np.arange(a, max(b, a + 2))
    index = index[index < len(path)]
    return index[::-1] if variant.reverse else index
