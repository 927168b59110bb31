"""Object parts: meshes and exit distances."""

from __future__ import annotations

import numpy as np

from toolkit.sim.objects import BOX, PART_DTYPE, exit_distance, part_columns


def test_exit_distance_known_answers() -> None:
    parts = np.array([(1, BOX, 0.0, 0.0, 4.0, 2.0, 0.0, 0.0, 2.0),
                      (2, 1, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 2.0)], dtype=PART_DTYPE)  # fmt: skip
    cols = part_columns(parts)
    h = np.sqrt(0.5)
    origin = np.array(
        [[0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 0, 1.5], [3, 0, 1]], np.float32
    )
    dirs = np.array([[1, 0, 0], [h, h, 0], [0, 0, 1], [0, -1, 0], [h, 0, h], [1, 0, 0]], np.float32)
    which = [0, 0, 0, 1, 1, 0]
    got = exit_distance(cols[which], origin, dirs)
    # Box 4 x 2 x 2 from its centre: +x leaves at 2; diagonal leaves the 1 m half-width at
    # 1 / cos 45 = 1.414; up leaves the top at 1. Cylinder r = 1: sideways 1; up at 45 deg
    # from z 1.5 the top (0.5 up) comes first: 0.5 / sin 45 = 0.707. Outside, moving away: 0.
    np.testing.assert_allclose(got, [2.0, np.sqrt(2.0), 1.0, 1.0, 0.5 / h, 0.0], atol=1e-5)
