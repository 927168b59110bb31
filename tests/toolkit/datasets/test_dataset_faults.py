"""Faults of a whole dataset that readers must refuse by name (issue 15, readers and ``info``).

An interrupted simulated world, a pose table with a repeated stamp, an empty ground-truth file,
an absurdly far pose, and hints a CLI user can act on. Every fixture is a hand-made file or two
in ``tmp_path``; no world is simulated.
"""

from __future__ import annotations

import json
import logging
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from diagnosis.cli import main
from tests.fixtures.datasets import (
    STAMPS_US,
    tiny_clouds,
    write_kitti,
    write_mulran,
    write_nclt,
    write_pcd,
)
from toolkit.core.errors import DatasetError
from toolkit.datasets import detect_format, list_sessions, open_session, simulation_state
from toolkit.datasets.info import DatasetInfo, SessionInfo, describe
from toolkit.datasets.nclt import open_nclt, read_groundtruth
from toolkit.datasets.scan import MAX_POSITION_M, Session, Skipped, SkipReport
from toolkit.image.preprocess import preprocess

NCLT_DATE = "2012-01-22"


def nclt_gt(root: Path) -> Path:
    return root / "ground_truth" / f"groundtruth_{NCLT_DATE}.csv"


# --------------------------------------------------------------------------- interrupted world
def sim_world(root: Path, *, complete: bool, manifest: dict[str, object] | None = None) -> Path:
    """An NCLT-layout folder carrying the simulator's markers: ``sim/config.json`` (written
    first), ``sim/complete.json`` (last) when ``complete``, and a root ``manifest.json``."""
    write_nclt(root, tiny_clouds())
    (root / "sim").mkdir()
    (root / "sim" / "config.json").write_text(json.dumps({"version": 3, "size": "tiny"}))
    if complete:
        (root / "sim" / "complete.json").write_text(json.dumps({"run": {}, "summary": {}}))
    if manifest is not None:
        (root / "manifest.json").write_text(json.dumps(manifest))
    return root


INTERRUPTED = r"incomplete simulated world .*interrupted.*run `mapdiag simulate` again"


def test_a_killed_simulation_is_refused_by_every_reader_entry(tmp_path: Path) -> None:
    """Regression: a `simulate` killed half-way (no completion marker) was accepted by `info`
    and `preprocess` without a word, as a smaller dataset."""
    root = sim_world(tmp_path / "world", complete=False)
    assert simulation_state(root) == "interrupted"
    for call in (
        lambda: detect_format(root),
        lambda: list_sessions("nclt", root),
        lambda: open_session("nclt", root, NCLT_DATE),
        lambda: open_nclt(root, NCLT_DATE),
        lambda: describe(root),
        lambda: preprocess(root, tmp_path / "stacks", progress=False),
    ):
        with pytest.raises(DatasetError, match=f"^{re.escape(str(root))}: {INTERRUPTED}"):
            call()
    assert not (tmp_path / "stacks").exists()


def test_the_cli_says_it_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = sim_world(tmp_path / "world", complete=False)
    assert main(["info", str(root)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and re.search(INTERRUPTED, err) and "a bug" not in err


@pytest.mark.parametrize(
    ("complete", "manifest", "state"),
    [
        (True, None, "complete"),  # a world from before manifests
        (False, {"kind": "simulated world", "complete": True}, "complete"),  # manifest only
        (True, {"kind": "simulated world", "complete": False}, "interrupted"),  # being rewritten
        (False, {"kind": "simulated world", "complete": False}, "interrupted"),
        (False, {"kind": "detection", "complete": True}, "interrupted"),  # not the world's
    ],
)
def test_simulation_state_reads_the_simulators_own_markers(
    tmp_path: Path, complete: bool, manifest: dict[str, object] | None, state: str
) -> None:
    root = sim_world(tmp_path / "world", complete=complete, manifest=manifest)
    assert simulation_state(root) == state
    if state == "complete":
        assert len(open_session("nclt", root, NCLT_DATE)) == 3
    else:
        with pytest.raises(DatasetError, match=INTERRUPTED):
            open_session("nclt", root, NCLT_DATE)


def test_a_dataset_without_simulator_markers_is_not_a_simulated_world(tmp_path: Path) -> None:
    write_nclt(tmp_path, tiny_clouds())
    (tmp_path / "sim").mkdir()  # a folder name proves nothing
    (tmp_path / "manifest.json").write_text("{not json")
    assert simulation_state(tmp_path) == "not simulated"
    assert len(open_session("nclt", tmp_path, NCLT_DATE)) == 3


def test_an_unreadable_world_manifest_counts_as_unfinished(tmp_path: Path) -> None:
    root = sim_world(tmp_path / "world", complete=True)
    (root / "manifest.json").write_text('{"kind": "simulated wor')  # cut by a kill
    assert simulation_state(root) == "interrupted"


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


# --------------------------------------------------------------------------- far poses
FAR = r"pose position x, y, z = 1e\+09, .* beyond 1e\+07 m"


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


def test_a_session_refuses_non_finite_and_far_poses_naming_the_scan(tmp_path: Path) -> None:
    paths = [tmp_path / "a.bin", tmp_path / "b.bin"]
    poses = np.stack([np.eye(4)] * 2)
    poses[1, 0, 3] = 2e7
    with pytest.raises(DatasetError, match=r"session s: scan .*b.bin: pose position x, y, z = 2e"):
        Session("s", "test", paths, STAMPS_US[:2], poses, np.load)
    poses[1, 0, 3] = np.nan
    with pytest.raises(DatasetError, match=r"session s: the pose of scan .*b.bin has NaN"):
        Session("s", "test", paths, STAMPS_US[:2], poses, np.load)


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


# --------------------------------------------------------------------------- hints
def _message(call: object) -> str:
    with pytest.raises(DatasetError) as err:
        call()  # type: ignore[operator]
    return str(err.value)


def _library_only(message: str) -> None:
    """Library argument names appear only inside "(library: ...)", after a CLI-usable step."""
    outside = re.sub(r"\(library: [^()]*(\([^()]*\)[^()]*)*\)", "", message)
    for name in ("pose_file=", "without_poses=", "index_from=", "tr='"):
        assert name not in outside, message
    assert "(library: " in message


def test_reader_hints_say_what_a_cli_user_can_do(tmp_path: Path) -> None:
    """Regression: hints named library arguments with no CLI flag (`pass pose_file=...`,
    `without_poses=True`) as if they were the remedy."""
    kitti = tmp_path / "kitti"
    name, _ = write_kitti(kitti, tiny_clouds())
    (kitti / "poses" / f"{name}.txt").unlink()
    msg = _message(lambda: open_session("kitti", kitti, name))
    _library_only(msg)
    assert f"put the sequence's poses at {kitti / 'poses' / f'{name}.txt'}" in msg

    seq = kitti / "sequences" / name
    (seq / "a_poses.txt").write_text("")
    (seq / "b_poses.txt").write_text("")
    msg = _message(lambda: open_session("kitti", kitti, name))
    _library_only(msg)
    assert "rename the right one poses.txt" in msg

    (seq / "a_poses.txt").unlink()
    (seq / "b_poses.txt").unlink()
    seq.rename(kitti / "sequences" / "13")  # no calib.txt, and no Tr preset for sequence 13
    np.savetxt(kitti / "poses" / "13.txt", np.tile(np.eye(4)[:3].ravel(), (3, 1)))
    msg = _message(lambda: open_session("kitti", kitti, "13"))
    _library_only(msg)
    assert "copy the sequence's calib.txt" in msg

    pcd = tmp_path / "pcd"
    name, _ = write_pcd(pcd, tiny_clouds())
    (pcd / "poses.txt").unlink()
    msg = _message(lambda: open_session("pcd", pcd, name))
    _library_only(msg)
    assert f"put the session's poses at {pcd / name / 'poses.txt'}" in msg
    (pcd / name / "full1.pcd").rename(pcd / name / "scan2.pcd")  # pairs with row 2 too
    (pcd / "poses.txt").write_text("1,0,0,0\n0,1,0,0\n0,0,1,0\n0,0,0,1\n" * 3)
    msg = _message(lambda: open_session("pcd", pcd, name))
    _library_only(msg)
    assert "rename one of them" in msg

    mulran = tmp_path / "mulran"
    name, _ = write_mulran(mulran, tiny_clouds())
    (mulran / name / "global_pose.csv").unlink()
    msg = _message(lambda: open_session("mulran", mulran, name))
    _library_only(msg)
    assert f"put the sequence's global_pose.csv in {mulran / name}" in msg
