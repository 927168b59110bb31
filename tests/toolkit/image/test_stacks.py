"""The one stack writer and the chunked read of stack images (known answers)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from toolkit.core.errors import DatasetError
from toolkit.core.io import read_json
from toolkit.image.stacks import float_batches, read_table, write_stack


class _Images:
    """What :func:`float_batches` reads from a stack."""

    def __init__(self, n: int) -> None:
        self.images = np.arange(n * 4, dtype=np.uint8).reshape(n, 1, 2, 2)

    def float_images(self, index: np.ndarray) -> np.ndarray:
        return np.asarray(self.images[index], dtype=np.float32) / 255.0


def test_float_batches_reads_in_order_in_chunks() -> None:
    stack = _Images(10)
    indices = np.array([9, 0, 3, 4, 7])
    got = list(float_batches(stack, indices, 2))  # type: ignore[arg-type]
    assert [c.tolist() for c, _ in got] == [[9, 0], [3, 4], [7]]
    np.testing.assert_array_equal(np.concatenate([b for _, b in got]), stack.float_images(indices))
    assert list(float_batches(stack, np.zeros(0, int), 3)) == []  # type: ignore[arg-type]


def _write(out: Path, kept: dict[int, np.ndarray], rows: int) -> np.ndarray:
    poses = np.tile(np.eye(4), (rows, 1, 1))
    poses[:, 0, 3] = np.arange(rows)
    return write_stack(
        out,
        iter(sorted(kept.items())),
        rows,
        poses,
        np.arange(rows, dtype=np.int64) * 10,
        np.arange(rows, dtype=np.int64) % 2,
        params={"p": 1},
        bev=None,
        source={"session": "s"},
        meta=lambda idx: {"kept": idx.tolist()},
        empty="nothing kept",
    )


@pytest.mark.parametrize("kept_rows", [[0, 1, 2, 3], [1, 3]])
def test_write_stack_keeps_the_rows_it_is_given(tmp_path: Path, kept_rows: list[int]) -> None:
    images = {i: np.full((3, 2, 5), 10 * i, np.uint8) for i in kept_rows}
    idx = _write(tmp_path, images, 4)
    assert idx.tolist() == kept_rows
    stored = np.load(tmp_path / "images.npy")
    assert stored.shape == (len(kept_rows), 3, 2, 5)  # rewritten to the kept rows only
    np.testing.assert_array_equal(stored, np.stack([images[i] for i in kept_rows]))
    table = read_table(tmp_path / "table.csv")
    assert table["scan_index"].tolist() == kept_rows
    assert table["stamp"].tolist() == [10 * i for i in kept_rows]
    assert (table["place"] == -1).all()
    np.testing.assert_array_equal(np.load(tmp_path / "poses.npy")[:, 0, 3], kept_rows)
    meta = read_json(tmp_path / "meta.json")
    assert set(meta) == {"version", "params", "bev", "source", "count", "kept"}
    assert meta["count"] == len(kept_rows) and meta["kept"] == kept_rows
    # every kept row: the file is the memmap np.save would have written
    if len(kept_rows) == 4:
        np.save(tmp_path / "direct.npy", stored, allow_pickle=False)
        assert (tmp_path / "direct.npy").read_bytes() == (tmp_path / "images.npy").read_bytes()


def test_write_stack_without_an_image_raises_and_leaves_no_file(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="nothing kept"):
        _write(tmp_path, {}, 3)
    assert list(tmp_path.iterdir()) == []
