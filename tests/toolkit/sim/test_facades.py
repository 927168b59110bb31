"""Facades: a footprint's four wall faces and the windows placed on them."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.sim.facades import FLOOR_M, facade, faces
from toolkit.sim.lot import Lot
from toolkit.sim.objects import KIND_CODE, ObjectSet
from toolkit.sim.seasons import Slots

BLOCK = np.array([[-30.0, -30.0], [30.0, -30.0], [30.0, 30.0], [-30.0, 30.0]])


def test_faces_go_round_the_footprint_with_outward_normals() -> None:
    lot = Lot(BLOCK)
    got = list(faces(lot, (2.0, 1.0, 10.0, 4.0, 0.0)))
    assert [n for *_, n in got] == pytest.approx([10.0, 4.0, 10.0, 4.0])
    np.testing.assert_allclose([a for a, *_ in got], [[-3, -1], [7, -1], [7, 3], [-3, 3]])
    for a, d, out, length in got:
        middle = a + d * length / 2
        # The outward normal points away from the footprint's centre.
        assert float(np.dot(middle - np.array([2.0, 1.0]), out)) > 0
        assert float(np.dot(d, out)) == pytest.approx(0.0)


def test_windows_are_on_every_floor_just_proud_of_the_wall() -> None:
    lot = Lot(BLOCK)
    objs = ObjectSet.empty()
    facade(
        lot, (0.0, 0.0, 20.0, 12.0, 0.0), 2 * FLOOR_M + 1.0, objs, Slots(), np.random.default_rng(0)
    )
    window = objs.kinds.index(KIND_CODE["window"])
    table = objs.table()
    panes = table[table["obj"] == window]
    assert sorted(set(np.round(panes["z0"], 3))) == [0.9, 4.5]  # sills of two floors
    # Every pane's centre lies 2 cm outside the 20 x 12 m footprint.
    outside = np.maximum(np.abs(panes["x"]) - 10.0, np.abs(panes["y"]) - 6.0)
    np.testing.assert_allclose(outside, 0.02, atol=1e-3)
