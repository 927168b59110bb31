"""The `info` table of a dataset."""

from __future__ import annotations

import re
from pathlib import Path

from toolkit.datasets.info import DatasetInfo, SessionInfo
from toolkit.datasets.scan import Skipped, SkipReport


def test_the_info_table_keeps_its_columns_with_wide_values() -> None:
    wide = SessionInfo(
        "a-long-session-name-2012-01-22", 1234567, 12, 3.6e7, 9.9e9, (-1e7, 1e7, -5e6, 5e6),
        1234567, 99999, SkipReport(),
    )  # fmt: skip
    plain = SessionInfo("09", 3, 1, 7.2, 10.0, (0.0, 1.0, 0.0, 0.0), 1, 1, SkipReport())
    text = DatasetInfo(Path("/data"), "kitti", 40.0, 20, [plain, wide]).render()
    header, *rows = text.splitlines()[1:]
    columns = header.split("  extent")[0].split()
    assert len(columns) == 8
    for row, expected in zip(rows, (["09", "3", "1", "0.00", "0.01", "1", "1", "0"],
                                    ["a-long-session-name-2012-01-22", "1234567", "12",
                                     "10000.00", "9900000.00", "1234567", "99999", "0"])):  # fmt: skip
        assert row.split()[:8] == expected
        assert re.search(r"\d  \[", row)  # two spaces before the extent, as in the header
    # numbers are right-aligned under their titles
    for row in rows:
        for title in ("scans", "km", "skipped"):
            end = header.index(title) + len(title)
            assert row[end - 1].isdigit() and row[end] == " "


def test_the_usual_info_table_is_unchanged() -> None:
    skips = SkipReport([Skipped(Path("/x/9.bin"), "empty scan (0 points)")])
    s = SessionInfo("2012-01-22", 3, 1, 7.2, 10.0, (0.0, 1.0, 0.0, 0.0), 1, 1, skips)
    assert DatasetInfo(Path("/x"), "nclt", 40.0, 20, [s]).render().splitlines()[1:] == [
        "session         scans  trav  hours     km  cells  places  skipped  extent x / y [m]",
        "2012-01-22          3     1   0.00   0.01      1       1        1  [0, 1] / [0, 0]",
        "              1 scan(s) left out: 9.bin (empty scan (0 points))",
    ]
