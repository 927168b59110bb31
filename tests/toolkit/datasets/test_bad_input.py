"""The bad-input matrix: every reader x every fault x the bad scan first / in the middle / last.

A run over a session with one bad scan completes, leaves that scan out and names it, with its
reason, in the stack's ``meta.json``, exactly as ``mapdiag info`` reports it; ``strict=True``
raises naming the file. A root of another layout is one error naming the root and the layout
expected, and writes nothing. Fixtures are hand-made 5-scan sessions (``test_datasets``'s
writers), so the whole matrix runs in seconds.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np
import pytest

from tests.fixtures.datasets import WRITERS, tiny_clouds, truncate
from toolkit.core.errors import DatasetError, ScanError
from toolkit.datasets import READERS, detect_format, list_sessions, open_session
from toolkit.datasets.info import describe
from toolkit.datasets.nclt import read_groundtruth, write_groundtruth
from toolkit.image.places import PlaceConfig
from toolkit.image.preprocess import PreprocessConfig, preprocess

#: 5 scans 2 s apart: a scan can lose its pose (NCLT, MulRan: no pose row near its stamp)
#: without its neighbours losing theirs.
STAMPS = 1_000_000 + 2_000_000 * np.arange(5, dtype=np.int64)
POSITIONS = {"first": 0, "middle": 2, "last": 4}
#: fault -> a word every reader's reason for it contains.
FAULTS = {"truncated": "truncated", "nan": "NaN", "empty": "empty", "missing_pose": "pose"}
#: NCLT stores uint16 coordinates: a NaN or infinite point cannot be written in it.
IMPOSSIBLE = {("nclt", "nan")}
CASES = [
    (fmt, fault, pos)
    for fmt in sorted(READERS)
    for fault in FAULTS
    for pos in POSITIONS
    if (fmt, fault) not in IMPOSSIBLE
]


def _drop_pose(fmt: str, root: Path, name: str, k: int) -> None:
    """Take the pose of scan ``k`` away, the way each format loses one."""
    if fmt == "nclt":  # no ground-truth row within 1 s of its stamp
        gt = root / "ground_truth" / f"groundtruth_{name}.csv"
        t, poses = read_groundtruth(gt)
        keep = np.abs(t - STAMPS[k]) > 1_000_000
        write_groundtruth(gt, t[keep], poses[keep])
    elif fmt == "mulran":  # its line of global_pose.csv is gone
        csv = root / name / "global_pose.csv"
        lines = csv.read_text().splitlines()
        csv.write_text("\n".join(lines[:k] + lines[k + 1 :]) + "\n")
    else:  # row-indexed pose files (KITTI, PCD): a row that is not a pose
        path = root / "poses" / f"{name}.txt" if fmt == "kitti" else root / "poses.txt"
        lines = path.read_text().splitlines()
        row = k if fmt == "kitti" else 4 * k  # PCD: 4x4 blocks of 4 lines
        lines[row] = re.sub(r"[^ ,]+", "nan", lines[row], count=2)
        path.write_text("\n".join(lines) + "\n")


def make_session(fmt: str, root: Path, fault: str, k: int) -> tuple[str, list[Path]]:
    """A 5-scan session of ``fmt`` under ``root`` whose scan ``k`` has ``fault``."""
    clouds = tiny_clouds(n=400, count=len(STAMPS))
    if fault == "nan":
        clouds[k][7, 1] = np.nan
        clouds[k][9, 2] = np.inf
    name, paths = WRITERS[fmt](root, clouds, STAMPS)
    if fault == "truncated":
        truncate(paths[k])
    elif fault == "empty":
        paths[k].write_bytes(b"")
    elif fault == "missing_pose":
        _drop_pose(fmt, root, name, k)
    return name, paths


@pytest.mark.parametrize(("fmt", "fault", "position"), CASES)
def test_one_bad_scan_is_reported_and_skipped(
    fmt: str, fault: str, position: str, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """One bad scan anywhere in a session costs that scan only, and is named with its reason
    the same way by ``info``, the log and the stack (regression: ``info`` said 4 scans skipped
    for lack of a pose, ``preprocess`` said 0 and its ``meta.json`` listed none; the NCLT
    warning gave the count without the files)."""
    k = POSITIONS[position]
    root = tmp_path / "data"
    name, paths = make_session(fmt, root, fault, k)
    config = PreprocessConfig(places=PlaceConfig(min_images=1))
    with caplog.at_level(logging.WARNING):
        result = preprocess(root, tmp_path / "stacks", config, format=fmt, progress=False)
    assert paths[k].name in caplog.text

    stack = result.stacks[name]
    assert len(stack) == len(paths) - 1
    skipped = stack.meta["skipped"]
    assert [s["path"] for s in skipped] == [str(paths[k])]
    assert FAULTS[fault] in skipped[0]["reason"]
    info = describe(root, format=fmt, min_images=1, check=True).sessions[0]
    assert info.skips.to_list() == skipped

    with pytest.raises(ScanError, match=re.escape(paths[k].name)):
        list(open_session(fmt, root, name, strict=True))


@pytest.mark.parametrize("fmt", sorted(READERS))
def test_a_root_of_another_layout_is_one_error_naming_what_was_expected(
    fmt: str, tmp_path: Path
) -> None:
    """Regression: ``info --format nclt`` on a KITTI folder printed an empty table (rc 0), and
    ``preprocess --format pcd`` on one died with an IndexError."""
    other = next(f for f in sorted(READERS) if f != fmt)
    root = tmp_path / "data"
    make_session(other, root, "none", 0)
    for call in (
        lambda: list_sessions(fmt, root),
        lambda: describe(root, format=fmt),
        lambda: preprocess(root, tmp_path / "stacks", format=fmt, progress=False),
    ):
        with pytest.raises(DatasetError) as err:
            call()
        message = str(err.value)
        assert message.startswith(f"{root}: no {fmt} session found (expected ")
        assert f"looks like format {other!r}" in message
    assert not (tmp_path / "stacks").exists()


def test_a_missing_root_is_said_not_to_exist(tmp_path: Path) -> None:
    """Regression: a path that does not exist was reported as "no known dataset layout"."""
    missing = tmp_path / "nowhere"
    for call in (
        lambda: detect_format(missing),
        lambda: list_sessions("nclt", missing),
        lambda: describe(missing),
        lambda: preprocess(missing, progress=False),
    ):
        with pytest.raises(DatasetError, match=f"^{re.escape(str(missing))}: does not exist$"):
            call()
