"""Stamped pose tables (NCLT ground truth, MulRan ``global_pose.csv``): read, checked by line.

What every reader of a comma-separated pose table needs, so that each fault is one
:class:`DatasetError` naming the file and the line, never a numpy warning or an internal error:

* an empty file (or one of comments only) is "empty", without numpy's "input contained no data";
* a line that is not a row of numbers is named by its line number;
* a stamp given twice: an exact repeat of an earlier row is dropped with a warning (nothing is
  ambiguous), two *different* poses at one stamp are refused (which one is the truth?);
* a position beyond :data:`toolkit.datasets.scan.MAX_POSITION_M` is refused (a unit or parsing error).
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from toolkit.core.errors import DatasetError
from toolkit.datasets.scan import far_positions, position_error

log = logging.getLogger(__name__)


def read_lines(path: Path, what: str) -> list[str]:
    """The lines of a text table; :class:`DatasetError` when unreadable or holding no rows."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: cannot read the {what}: {exc}") from exc
    if not any(_is_data(line) for line in lines):
        raise DatasetError(f"{path}: empty {what}: it holds no rows")
    return lines


def _is_data(line: str) -> bool:
    """A line ``np.loadtxt`` reads (not blank, not only a ``#`` comment)."""
    return bool(line.split("#", 1)[0].strip())


def data_line_numbers(lines: Sequence[str]) -> np.ndarray:
    """1-based file line number of each row ``np.loadtxt`` returns for ``lines``."""
    return np.asarray([no for no, line in enumerate(lines, 1) if _is_data(line)], dtype=np.int64)


def _first_bad_line(lines: Sequence[str], columns: int) -> str | None:
    for no, line in enumerate(lines, 1):
        if not _is_data(line):
            continue
        fields = line.split("#", 1)[0].split(",")
        try:
            [float(f) for f in fields]
        except ValueError:
            return f"line {no} is not a row of numbers: {line.strip()[:60]!r}"
        if len(fields) != columns:
            return f"line {no} has {len(fields)} values, not {columns}"
    return None


def load_table(
    path: Path, lines: list[str], columns: int, what: str, *, dtype: type = np.float64, **kw: object
) -> np.ndarray:
    """``np.loadtxt`` of comma-separated ``lines`` as ``[K, columns]`` (or ``usecols``' shape),
    a bad line named by its number; ``columns`` is what every line must hold."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # no data: refused by read_lines
            table = np.loadtxt(lines, delimiter=",", dtype=dtype, **kw)  # type: ignore[call-overload]
    except ValueError as exc:
        why = _first_bad_line(lines, columns) or str(exc)
        raise DatasetError(f"{path}: not a {what}: {why}") from exc
    return np.asarray(table)


def _lines_text(numbers: Sequence[int], limit: int = 5) -> str:
    shown = ", ".join(str(n) for n in numbers[:limit])
    more = f" and {len(numbers) - limit} more" if len(numbers) > limit else ""
    return f"{shown}{more}"


def check_far(path: Path, positions: np.ndarray, rows: np.ndarray, lines: Sequence[str]) -> None:
    """Refuse a row whose position (``[K, 3]``, metres) is beyond ``MAX_POSITION_M``; ``rows``
    are the indices of the positions among the rows of ``lines`` (to name the line)."""
    far = far_positions(positions)
    if len(far):
        line_of = data_line_numbers(lines)[rows]
        raise DatasetError(f"{path}: {position_error(positions, far, line_of, 'line')}")


def drop_repeated_stamps(
    path: Path,
    stamps: np.ndarray,
    values: np.ndarray,
    rows: np.ndarray,
    lines: Sequence[str],
    unit: str,
) -> np.ndarray:
    """Indices (into the sorted-by-stamp rows) to keep; ``stamps`` sorted, ``values`` the
    rest of each row, ``rows`` their indices among the rows of ``lines``. An exact repeat of
    the previous row is dropped with a warning naming its line; a stamp with two different
    rows is refused naming both lines."""
    same = np.flatnonzero(np.diff(stamps) == 0) + 1  # row i repeats the stamp of row i - 1
    if len(same) == 0:
        return np.arange(len(stamps))
    line_of = data_line_numbers(lines)[rows]  # only now: a Python pass over every line
    differ = [i for i in same if not np.array_equal(values[i], values[i - 1])]
    if differ:
        i = differ[0]
        more = f" ({len(differ)} stamps so)" if len(differ) > 1 else ""
        raise DatasetError(
            f"{path}: lines {line_of[i - 1]} and {line_of[i]} give two different poses for "
            f"the same time {int(stamps[i])} {unit}{more}; remove the wrong one"
        )
    log.warning(
        "%s: line(s) %s repeat the row before them exactly; each kept once",
        path,
        _lines_text([int(line_of[i]) for i in same]),
    )
    return np.setdiff1d(np.arange(len(stamps)), same)
