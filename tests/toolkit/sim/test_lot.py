"""A block's occupancy raster: insetting its quad, reserving footprints, its local frame."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.sim.lot import Lot, inset_quad


def test_inset_of_a_square_moves_every_edge_in() -> None:
    square = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])  # counter-clockwise
    np.testing.assert_allclose(inset_quad(square, 1.0), [[1, 1], [9, 1], [9, 9], [1, 9]])


def test_a_footprint_is_reserved_once_and_must_lie_inside() -> None:
    lot = Lot(np.array([[0.0, 0.0], [20.0, 0.0], [20.0, 10.0], [0.0, 10.0]]))
    assert lot.shape == (40, 20) and lot.yaw == 0.0
    free = int(lot.free_mask.sum())
    assert lot.place([(0.0, 0.0, 4.0, 2.0, 0.0)], margin=0.0)
    assert free - int(lot.free_mask.sum()) == 8 * 4  # 4 m x 2 m of 0.5 m cells
    assert not lot.place([(1.0, 0.0, 4.0, 2.0, 0.0)])  # overlaps the first
    assert not lot.place([(9.0, 0.0, 4.0, 2.0, 0.0)])  # sticks out of the block
    assert lot.place([(-6.0, 2.0, 4.0, 2.0, np.pi / 2)], margin=0.25)


def test_local_and_world_frames() -> None:
    # A block rotated by 90 degrees: its first edge runs along +y.
    lot = Lot(np.array([[0.0, 0.0], [0.0, 20.0], [-10.0, 20.0], [-10.0, 0.0]]))
    assert lot.yaw == pytest.approx(np.pi / 2)
    x, y, yaw = lot.to_world(10.0, 0.0, 0.1)
    assert (x, y, yaw) == pytest.approx((-5.0, 20.0, np.pi / 2 + 0.1))
    kind, *box = lot.box((0.0, 0.0, 4.0, 2.0, 0.0), 0.0, 3.0)
    assert kind == "box" and box == pytest.approx([-5.0, 10.0, 4.0, 2.0, np.pi / 2, 0.0, 3.0])
