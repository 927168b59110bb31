from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from diagnosis.evidence.twin import map_twins, nearest_images, warp_to_live
from toolkit.core.errors import ConfigError
from toolkit.core.geometry import planar_pose

RES = 0.5


def _image(h: int = 8, seed: int = 0) -> torch.Tensor:
    return torch.from_numpy(np.random.default_rng(seed).random((1, 1, h, h)).astype(np.float32))


class TestWarp:
    def test_same_pose_is_identity(self) -> None:
        x = _image()
        pose = planar_pose(3.0, -2.0, 0.7)[None]
        assert torch.equal(warp_to_live(x, pose, pose, RES), x)

    def test_one_pixel_forward_shifts_rows(self) -> None:
        # The live sensor stands one pixel ahead (+x) of the map image's: what the map saw at
        # row r (x) the live image sees one row lower in x, i.e. at row r + 1.
        x = _image()
        out = warp_to_live(x, planar_pose(0, 0, 0)[None], planar_pose(RES, 0, 0)[None], RES)
        assert torch.equal(out[0, 0, 1:], x[0, 0, :-1])
        assert (out[0, 0, 0] == 0).all()  # beyond the map image's window: empty

    def test_one_pixel_left_shifts_columns(self) -> None:
        x = _image()
        out = warp_to_live(x, planar_pose(0, 0, 0)[None], planar_pose(0, RES, 0)[None], RES)
        assert torch.equal(out[0, 0, :, 1:], x[0, 0, :, :-1])

    def test_half_turn_flips_both_axes(self) -> None:
        x = _image()
        out = warp_to_live(x, planar_pose(1, 1, 0)[None], planar_pose(1, 1, np.pi)[None], RES)
        assert torch.equal(out, torch.flip(x, dims=(2, 3)))

    def test_quarter_turn_rotates(self) -> None:
        # live heading = map heading + 90 deg: live x axis is map y axis.
        x = _image()
        out = warp_to_live(x, planar_pose(0, 0, 0)[None], planar_pose(0, 0, np.pi / 2)[None], RES)
        assert torch.equal(out[0, 0], torch.rot90(x[0, 0], k=-1))

    @settings(max_examples=25, deadline=None)
    @given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-np.pi, np.pi))
    def test_round_trip_inside_keeps_values(self, dx: float, dy: float, yaw: float) -> None:
        # Warped values are always values of the source image (nearest sampling) or 0.
        x = _image(12, 3)
        out = warp_to_live(x, planar_pose(0, 0, 0)[None], planar_pose(dx, dy, yaw)[None], RES)
        values = set(x.flatten().tolist()) | {0.0}
        assert set(out.flatten().tolist()) <= values

    def test_pose_count_checked(self) -> None:
        with pytest.raises(ValueError, match="poses"):
            warp_to_live(_image(), np.zeros((2, 4, 4)), np.zeros((1, 4, 4)), RES)


def test_nearest_images_known_answer() -> None:
    live = np.stack([planar_pose(0, 0, 0), planar_pose(9, 1, 0)])
    ref = np.stack([planar_pose(10, 0, 0), planar_pose(0.5, 0, 0), planar_pose(0, 0.5, 0)])
    idx, d = nearest_images(live, ref)
    assert idx.tolist() == [[1], [0]]  # tie 0.5 / 0.5 -> the lower index
    np.testing.assert_allclose(d, [[0.5], [np.sqrt(2)]])
    idx, d = nearest_images(live, ref, 3)
    assert idx.tolist() == [[1, 2, 0], [0, 1, 2]]  # nearest first
    assert (np.diff(d, axis=1) >= 0).all()
    with pytest.raises(ValueError, match="no image"):
        nearest_images(live, ref[:0])
    # a user's setting against a small map: a ConfigError (one line, exit 2), naming the flags
    with pytest.raises(ConfigError, match="4 twins from a map of 3 images.*--wfm-evidence-twins"):
        nearest_images(live, ref, 4)


def test_map_twins_reads_uint8_and_warps() -> None:
    maps = (np.arange(3 * 64).reshape(3, 1, 8, 8) % 255).astype(np.uint8)
    poses = np.stack([planar_pose(10.0 * k, 0, 0) for k in range(3)])
    live_pose = planar_pose(20.0, 0, 0)[None]
    tw = map_twins(torch.zeros(1, 1, 8, 8), live_pose, maps, poses, RES)
    assert tw.map_ids.tolist() == [[2]] and tw.distance_m[0, 0] == 0.0
    np.testing.assert_allclose(tw.images[0].numpy(), maps[2] / 255.0, rtol=1e-6)
    two = map_twins(torch.zeros(1, 1, 8, 8), live_pose, maps, poses, RES, count=2)
    assert two.views.shape == (1, 2, 1, 8, 8) and two.map_ids.tolist() == [[2, 1]]
    torch.testing.assert_close(two.images, tw.images)
    only = map_twins(torch.zeros(1, 1, 8, 8), live_pose, maps, poses, RES, np.array([0, 1]))
    assert only.map_ids.tolist() == [[1]]  # candidates: the nearest allowed image
    with pytest.raises(ValueError, match="differ"):
        map_twins(torch.zeros(1, 1, 4, 4), live_pose, maps, poses, RES)


def test_twin_difference_known_answer() -> None:
    from diagnosis.evidence.twin import twin_difference

    live = torch.zeros(1, 1, 6, 6)
    twin = torch.zeros(1, 1, 6, 6)
    live[0, 0, 1, 1] = 1.0  # matched by the twin's point one pixel over
    twin[0, 0, 1, 2] = 0.5
    live[0, 0, 4, 4] = 1.0  # an added point
    twin[0, 0, 0, 5] = 1.0  # a removed point
    d = twin_difference(live, twin, 1)
    assert d[0, 4, 4] == 1 and d[0, 0, 5] == 1 and d.sum() == 2
    assert twin_difference(live, twin, 0)[0, 1, 1] == 1  # no tolerance: a mismatch
