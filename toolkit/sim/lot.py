"""Occupancy raster of one city block, so that procedurally placed objects never overlap.

A block is the convex quadrilateral between four roads, shrunk by the road and sidewalk. It
gets a local frame (origin at its centre, ``u`` along its first edge); footprints are oriented
rectangles ``(cu, cv, length, width, yaw)`` in that frame, tested against a 0.5 m raster.
"""

from __future__ import annotations

import numpy as np

#: Raster cell [m]: finer than any gap we care about between placed objects.
LOT_RES_M = 0.5

Rect = tuple[float, float, float, float, float]


def inset_quad(quad: np.ndarray, distance_m: float) -> np.ndarray:
    """Shrink a counter-clockwise convex quadrilateral ``[4, 2]`` by ``distance_m`` per edge."""
    out = np.empty_like(quad)
    lines = []
    for k in range(4):
        a, b = quad[k], quad[(k + 1) % 4]
        d = (b - a) / np.linalg.norm(b - a)
        n = np.array([-d[1], d[0]])  # inward for counter-clockwise order
        lines.append((a + n * distance_m, d))
    for k in range(4):
        (p1, d1), (p2, d2) = lines[k - 1], lines[k]
        # p1 + s d1 = p2 + t d2
        m = np.array([d1, -d2]).T
        s = np.linalg.solve(m, p2 - p1)[0]
        out[k] = p1 + s * d1
    return out


class Lot:
    """The free space of one block (local frame, raster of :data:`LOT_RES_M` cells)."""

    def __init__(self, quad_world: np.ndarray) -> None:
        quad_world = np.asarray(quad_world, dtype=np.float64)
        self.origin = quad_world.mean(axis=0)
        e = (quad_world[1] - quad_world[0]) + (quad_world[2] - quad_world[3])
        self.yaw = float(np.arctan2(e[1], e[0]))
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        self.rot = np.array([[c, -s], [s, c]])  # local -> world
        self.quad = (quad_world - self.origin) @ self.rot  # world -> local (row vectors)
        self.lo = self.quad.min(axis=0)
        self.hi = self.quad.max(axis=0)
        shape = np.maximum(np.ceil((self.hi - self.lo) / LOT_RES_M).astype(int), 1)
        self.shape = (int(shape[0]), int(shape[1]))
        cu = self.lo[0] + (np.arange(self.shape[0]) + 0.5) * LOT_RES_M
        cv = self.lo[1] + (np.arange(self.shape[1]) + 0.5) * LOT_RES_M
        gu, gv = np.meshgrid(cu, cv, indexing="ij")
        inside = np.ones(self.shape, dtype=bool)
        for k in range(4):
            a, b = self.quad[k], self.quad[(k + 1) % 4]
            inside &= (b[0] - a[0]) * (gv - a[1]) - (b[1] - a[1]) * (gu - a[0]) >= 0
        self.free_mask = inside

    def edges(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The four edges ``(start, end)`` of the block, local frame, counter-clockwise."""
        return [(self.quad[k], self.quad[(k + 1) % 4]) for k in range(4)]

    def _cells(self, rect: Rect, margin: float) -> tuple[np.ndarray, np.ndarray] | None:
        cu, cv, length, width, yaw = rect
        hl, hw = length / 2 + margin, width / 2 + margin
        c, s = np.cos(yaw), np.sin(yaw)
        ext_u = abs(c) * hl + abs(s) * hw
        ext_v = abs(s) * hl + abs(c) * hw
        i0 = int(np.floor((cu - ext_u - self.lo[0]) / LOT_RES_M))
        i1 = int(np.ceil((cu + ext_u - self.lo[0]) / LOT_RES_M))
        j0 = int(np.floor((cv - ext_v - self.lo[1]) / LOT_RES_M))
        j1 = int(np.ceil((cv + ext_v - self.lo[1]) / LOT_RES_M))
        if i0 < 0 or j0 < 0 or i1 > self.shape[0] or j1 > self.shape[1]:
            return None
        ii = np.arange(i0, i1)[:, None]
        jj = np.arange(j0, j1)[None, :]
        du = self.lo[0] + (ii + 0.5) * LOT_RES_M - cu
        dv = self.lo[1] + (jj + 0.5) * LOT_RES_M - cv
        inside = (np.abs(du * c + dv * s) <= hl) & (np.abs(-du * s + dv * c) <= hw)
        gi, gj = np.nonzero(inside)
        return gi + i0, gj + j0

    def place(self, rects: list[Rect], margin: float = 0.5) -> bool:
        """Reserve ``rects`` (grown by ``margin``) if they are inside the block and free."""
        cells = []
        for r in rects:
            got = self._cells(r, margin)
            if got is None or not self.free_mask[got].all():
                return False
            cells.append(got)
        for got in cells:
            self.free_mask[got] = False
        return True

    def random_point(self, rng: np.random.Generator, border_m: float = 0.0) -> tuple[float, float]:
        """A uniform point of the block's bounding box, ``border_m`` in from its sides."""
        u = rng.uniform(self.lo[0] + border_m, max(self.hi[0] - border_m, self.lo[0] + border_m))
        v = rng.uniform(self.lo[1] + border_m, max(self.hi[1] - border_m, self.lo[1] + border_m))
        return float(u), float(v)

    def to_world(self, u: float, v: float, yaw: float = 0.0) -> tuple[float, float, float]:
        """Local ``(u, v, yaw)`` -> world ``(x, y, yaw)``."""
        x, y = self.origin + self.rot @ np.array([u, v])
        return float(x), float(y), float(yaw + self.yaw)

    def box(self, rect: Rect, z0: float, z1: float) -> tuple:
        """A world-frame box part (see :meth:`toolkit.sim.objects.ObjectSet.add`) for ``rect``."""
        x, y, yaw = self.to_world(rect[0], rect[1], rect[4])
        return ("box", x, y, rect[2], rect[3], yaw, z0, z1)

    def cyl(self, u: float, v: float, radius: float, z0: float, z1: float) -> tuple:
        """A world-frame cylinder part at local ``(u, v)``."""
        x, y, _ = self.to_world(u, v)
        return ("cyl", x, y, radius, z0, z1)
