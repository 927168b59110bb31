"""What a dataset holds: sessions, scans, traversals, extent, places, skipped scans."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolkit.core.config import from_dict
from toolkit.datasets import detect_format, list_sessions, open_session
from toolkit.datasets.scan import SkipReport
from toolkit.image.places import PlaceConfig, cell_of


@dataclass
class SessionInfo:
    name: str
    scans: int
    traversals: int
    duration_s: float
    path_m: float
    extent_m: tuple[float, float, float, float]  # x min, x max, y min, y max
    cells: int
    places: int
    skips: SkipReport

    @property
    def skipped(self) -> int:
        return self.skips.total


@dataclass
class DatasetInfo:
    root: Path
    format: str
    cell_m: float
    min_images: int
    sessions: list[SessionInfo]

    def render(self) -> str:
        """The table ``mapdiag info`` prints: each column as wide as its widest cell, so long
        session names and large numbers never run into each other."""
        head = (
            f"{self.root}  (format {self.format}, {len(self.sessions)} session(s), "
            f"{self.cell_m:g} m place cells, >= {self.min_images} images per place)"
        )
        titles = ["session", "scans", "trav", "hours", "km", "cells", "places", "skipped"]
        rows = []
        for s in self.sessions:
            x0, x1, y0, y1 = s.extent_m
            rows.append(
                [
                    s.name,
                    str(s.scans),
                    str(s.traversals),
                    f"{s.duration_s / 3600:.2f}",
                    f"{s.path_m / 1000:.2f}",
                    str(s.cells),
                    str(s.places),
                    str(s.skipped),
                    f"[{x0:.0f}, {x1:.0f}] / [{y0:.0f}, {y1:.0f}]",
                ]
            )
        # the usual widths, widened where a cell needs it (two spaces at least between cells)
        least = (14, 7, 6, 7, 7, 7, 8, 9)
        widths = [
            max(w, 2 + len(t), *(2 + len(r[k]) for r in rows))
            for k, (t, w) in enumerate(zip(titles, least))
        ]

        def line(cells: list[str]) -> str:
            first = f"{cells[0]:<{widths[0]}}"
            rest = "".join(f"{c:>{w}}" for c, w in zip(cells[1:8], widths[1:]))
            return f"{first}{rest}  {cells[8]}"

        lines = [head, line([*titles, "extent x / y [m]"])]
        for s, row in zip(self.sessions, rows):
            lines.append(line(row))
            if s.skips.total:
                lines.append(f"{'':<{widths[0]}}{s.skips.summary()}")
        return "\n".join(lines)


def describe(
    data: str | Path,
    *,
    format: str | None = None,
    cell_m: float = 40.0,
    min_images: int = 20,
    check: bool = False,
) -> DatasetInfo:
    """Summarise every session under ``data`` (``check=True`` reads every scan)."""
    config = from_dict(PlaceConfig, cell_m=cell_m, min_images=min_images)  # before any file
    data = Path(data)
    format = format or detect_format(data)
    infos = []
    for name in list_sessions(format, data):
        session = open_session(format, data, name)
        if check:
            for _ in session:
                pass
        xy = session.positions[:, :2]
        steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        jumps = np.diff(session.traversals) > 0
        _, counts = np.unique(cell_of(xy, config), axis=0, return_counts=True)
        infos.append(
            SessionInfo(
                name=name,
                scans=len(session),
                traversals=int(session.traversals.max()) + 1,
                duration_s=float(session.stamps[-1] - session.stamps[0]) / 1e6,
                path_m=float(steps[~jumps].sum()),
                extent_m=(
                    float(xy[:, 0].min()),
                    float(xy[:, 0].max()),
                    float(xy[:, 1].min()),
                    float(xy[:, 1].max()),
                ),
                cells=len(counts),
                places=int((counts >= min_images).sum()),
                skips=SkipReport.of(session),
            )
        )
    return DatasetInfo(data, format, cell_m, min_images, infos)
