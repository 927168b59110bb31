from __future__ import annotations

import numpy as np
import pytest

from toolkit.io import atomic_path, read_json, read_npy, write_json, write_npy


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
