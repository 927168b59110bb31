"""The pose tables every reader reads through (issue 15): repeated stamps, empty files, lines
that are not numbers, absurdly far poses, named by file and line."""

from __future__ import annotations

import logging
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from diagnosis.cli import main
from tests.fixtures.datasets import (
    tiny_clouds,
    write_kitti,
    write_mulran,
    write_nclt,
    write_pcd,
)
from tests.fixtures.faults import FAR, NCLT_DATE, nclt_gt
from toolkit.core.errors import DatasetError
from toolkit.datasets import open_session
from toolkit.datasets.info import describe
from toolkit.datasets.nclt import read_groundtruth
from toolkit.datasets.scan import MAX_POSITION_M


# --------------------------------------------------------------------------- repeated stamps
def test_two_poses_at_one_ground_truth_time_are_refused_naming_both_lines(tmp_path: Path) -> None:
    """Regression: internal error "Times must be in strictly increasing order (a bug)"."""
    write_nclt(tmp_path, tiny_clouds())
    lines = nclt_gt(tmp_path).read_text().splitlines()
    fields = lines[2].split(",")
    fields[1] = "5.0"
    lines.insert(3, ",".join(fields))
    nclt_gt(tmp_path).write_text("\n".join(lines) + "\n")
    expected = rf"^{re.escape(str(nclt_gt(tmp_path)))}: lines 3 and 4 give two different poses"
    with pytest.raises(DatasetError, match=expected + rf".* time {fields[0]} us"):
        open_session("nclt", tmp_path, NCLT_DATE)
    assert main(["info", str(tmp_path)]) == 2


def test_an_exactly_repeated_ground_truth_row_is_kept_once_with_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    write_nclt(tmp_path, tiny_clouds())
    lines = nclt_gt(tmp_path).read_text().splitlines()
    count = len(lines)
    nclt_gt(tmp_path).write_text("\n".join([*lines, lines[1]]) + "\n")  # appended again
    with caplog.at_level(logging.WARNING):
        t, _ = read_groundtruth(nclt_gt(tmp_path))
        session = open_session("nclt", tmp_path, NCLT_DATE)
    assert len(t) == count and np.all(np.diff(t) > 0) and len(session) == 3
    assert f"line(s) {count + 1} repeat the row before them exactly" in caplog.text


def test_mulran_repeated_stamps(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    name, _ = write_mulran(tmp_path, tiny_clouds())
    csv = tmp_path / name / "global_pose.csv"
    lines = csv.read_text().splitlines()
    csv.write_text("\n".join([*lines, lines[0]]) + "\n")
    with caplog.at_level(logging.WARNING):
        assert len(open_session("mulran", tmp_path, name)) == 3
    assert "line(s) 4 repeat the row" in caplog.text
    stamp, *_ = lines[0].split(",")
    csv.write_text("\n".join([*lines, f"{stamp}," + ",".join(["0.5"] * 12)]) + "\n")
    with pytest.raises(DatasetError, match=rf"lines 1 and 4 give two different poses .*{stamp} ns"):
        open_session("mulran", tmp_path, name)


# --------------------------------------------------------------------------- empty files
@pytest.mark.parametrize("text", ["", "\n\n", "# utime,x,y,z,roll,pitch,yaw\n"])
def test_an_empty_ground_truth_csv_is_one_clean_error(tmp_path: Path, text: str) -> None:
    """Regression: numpy's "UserWarning: loadtxt: input contained no data" was printed, then
    "expected 7 columns ... got 1"."""
    write_nclt(tmp_path, tiny_clouds())
    nclt_gt(tmp_path).write_text(text)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(DatasetError, match=r"groundtruth_2012-01-22.csv: empty ground-truth"):
            open_session("nclt", tmp_path, NCLT_DATE)


def test_an_empty_mulran_pose_csv_is_one_clean_error(tmp_path: Path) -> None:
    name, _ = write_mulran(tmp_path, tiny_clouds())
    (tmp_path / name / "global_pose.csv").write_text("")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(DatasetError, match=r"global_pose.csv: empty MulRan global_pose.csv"):
            open_session("mulran", tmp_path, name)


def test_a_ground_truth_line_that_is_not_numbers_is_named(tmp_path: Path) -> None:
    write_nclt(tmp_path, tiny_clouds())
    lines = nclt_gt(tmp_path).read_text().splitlines()
    lines[4] = lines[4].replace(",", ",x", 1)
    nclt_gt(tmp_path).write_text("\n\n" + "\n".join(lines) + "\n")  # two blank lines first
    with pytest.raises(DatasetError, match=r"not a ground-truth CSV .*: line 7 is not a row"):
        open_session("nclt", tmp_path, NCLT_DATE)


def test_a_far_ground_truth_pose_is_refused_naming_file_and_line(tmp_path: Path) -> None:
    """Regression: a pose of 1e9 m was accepted and the `info` table garbled."""
    write_nclt(tmp_path, tiny_clouds())
    lines = nclt_gt(tmp_path).read_text().splitlines()
    fields = lines[2].split(",")
    fields[1] = "1e9"
    lines[2] = ",".join(fields)
    nclt_gt(tmp_path).write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=rf"groundtruth_2012-01-22.csv: line 3: {FAR}"):
        describe(tmp_path)


def test_far_poses_of_every_pose_file_format_are_refused(tmp_path: Path) -> None:
    kitti = tmp_path / "kitti"
    name, _ = write_kitti(kitti, tiny_clouds())
    path = kitti / "poses" / f"{name}.txt"
    rows = np.loadtxt(path)
    rows[1, 4] = 1e9  # frame 1's x (13 columns: time first)
    np.savetxt(path, rows)
    with pytest.raises(DatasetError, match=rf"{name}.txt: line 2: {FAR}"):
        open_session("kitti", kitti, name)

    pcd = tmp_path / "pcd"
    name, _ = write_pcd(pcd, tiny_clouds())
    lines = (pcd / "poses.txt").read_text().splitlines()
    lines[8] = re.sub(r"[^,]+$", "1e9", lines[8])  # block 2, row 0: its translation x
    (pcd / "poses.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=rf"poses.txt: 4x4 pose starting at line 9: {FAR}"):
        open_session("pcd", pcd, name)

    mulran = tmp_path / "mulran"
    name, _ = write_mulran(mulran, tiny_clouds())
    csv = mulran / name / "global_pose.csv"
    lines = csv.read_text().splitlines()
    fields = lines[2].split(",")
    fields[4] = "1e9"
    lines[2] = ",".join(fields)
    csv.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=rf"global_pose.csv: line 3: {FAR}"):
        open_session("mulran", mulran, name)


def test_utm_scale_positions_are_accepted(tmp_path: Path) -> None:
    """MulRan's global frame is UTM-like (northings of millions of metres): inside the bound."""
    name, _ = write_mulran(tmp_path, tiny_clouds())
    csv = tmp_path / name / "global_pose.csv"
    rows = []
    for line in csv.read_text().splitlines():
        fields = line.split(",")
        fields[4], fields[8] = "353000.5", "4026000.25"
        rows.append(",".join(fields))
    csv.write_text("\n".join(rows) + "\n")
    session = open_session("mulran", tmp_path, name)
    assert session.positions[:, 1].min() > 4e6 and MAX_POSITION_M >= 1e7
