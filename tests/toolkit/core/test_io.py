from __future__ import annotations

import numpy as np
import pytest

from toolkit.core.errors import DatasetError
from toolkit.core.io import atomic_path, read_json, read_npy, write_json, write_npy


def test_atomic_path_leaves_nothing_on_failure(tmp_path) -> None:
    dest = tmp_path / "out.txt"
    dest.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(dest) as tmp:
        tmp.write_text("half")
        raise RuntimeError("interrupted")
    assert dest.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_json_and_npy_round_trip(tmp_path) -> None:
    write_json(tmp_path / "a" / "m.json", {"ap": np.float32(0.5), "n": np.int64(3)})
    assert read_json(tmp_path / "a" / "m.json") == {"ap": 0.5, "n": 3}
    arr = np.arange(6, dtype=np.float32).reshape(2, 3)
    write_npy(tmp_path / "x.npy", arr)
    assert np.array_equal(read_npy(tmp_path / "x.npy"), arr)
    assert np.array_equal(read_npy(tmp_path / "x.npy", mmap=True), arr)


@pytest.mark.parametrize(("umask", "mode"), [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_follow_the_umask(tmp_path, umask: int, mode: int) -> None:
    """Regression: atomic writes used mkstemp, so every output (report.html included) was 0600
    under umask 022 and could not be shared; they now get 0666 & ~umask like any file."""
    import os
    import stat

    old = os.umask(umask)
    try:
        paths = [
            write_json(tmp_path / "m.json", {"a": 1}),
            write_npy(tmp_path / "x.npy", np.zeros(3)),
        ]
        with atomic_path(tmp_path / "y.npy", suffix=".npy") as tmp:
            np.save(tmp, np.ones(2), allow_pickle=False)
        paths.append(tmp_path / "y.npy")
        with atomic_path(tmp_path / "w.bin") as tmp:  # a writer that makes its own 0600 file
            tmp.unlink()
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT, 0o600))
        paths.append(tmp_path / "w.bin")
    finally:
        os.umask(old)
    assert [stat.S_IMODE(p.stat().st_mode) for p in paths] == [mode] * 4


def test_remove_temps_takes_only_what_a_killed_writer_left(tmp_path) -> None:
    """Regression: a killed preprocess left `.images.npy.*.npy` temp files for good."""
    import subprocess
    import sys

    from toolkit.core.io import is_temp, remove_temps

    killed = (
        "import os, sys; from toolkit.core.io import atomic_path\n"
        "with atomic_path(sys.argv[1], suffix='.npy') as tmp:\n"
        "    tmp.write_bytes(b'half'); os._exit(9)  # no cleanup, as under kill -9\n"
    )
    subprocess.run([sys.executable, "-c", killed, str(tmp_path / "images.npy")], check=False)
    (left,) = list(tmp_path.iterdir())
    assert is_temp(left) and left.name.startswith(".images.npy.tmp-")
    mine = [tmp_path / n for n in ("images.npy", ".hidden", "a.tmp-12345678", ".b.tmp-xyz")]
    for p in mine:
        p.write_text("mine")
    assert remove_temps(tmp_path) == [left]
    assert sorted(tmp_path.iterdir()) == sorted(mine)


def test_a_corrupt_json_or_npy_is_a_dataset_error_naming_it(tmp_path) -> None:
    """Regression: a truncated JSON escaped as a bare JSONDecodeError (a CLI traceback)."""
    (tmp_path / "a.json").write_text('{"cut')
    with pytest.raises(DatasetError, match=r"a\.json: not a valid JSON file"):
        read_json(tmp_path / "a.json")
    write_npy(tmp_path / "b.npy", np.arange(100))
    (tmp_path / "b.npy").write_bytes((tmp_path / "b.npy").read_bytes()[:90])
    for mmap in (False, True):
        with pytest.raises(DatasetError, match=r"b\.npy: not a readable \.npy array"):
            read_npy(tmp_path / "b.npy", mmap=mmap)
