"""Camera image folder + pose CSV -> ImageStack."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tests.fixtures.camera import quat_csv, rgb, write_images
from toolkit.core.errors import DatasetError
from toolkit.core.geometry import yaw_of
from toolkit.image.camera import ImageFolderConfig, read_image_folder, read_pose_csv


class TestPoseCSV:
    def test_optical_camera_looking_along_world_x_has_yaw_zero(self, tmp_path: Path) -> None:
        # An optical camera looking along world +x: z_cam = x_w, x_cam = -y_w, y_cam = -z_w,
        # so R_world_cam has columns (0,-1,0), (0,0,-1), (1,0,0); as a row-major 3 x 4 matrix
        # with the centre (5, 6, 1.5). In the body frame that is the identity rotation.
        m = "0 0 1 5  -1 0 0 6  0 -1 0 1.5"
        (tmp_path / "p.txt").write_text(f"# comment\nimg0.png {m}\n\nimg1.png {m} 3\n")
        rows = read_pose_csv(tmp_path / "p.txt")
        assert rows.names == ["img0.png", "img1.png"] and not rows.bad
        np.testing.assert_allclose(rows.poses[0][:3, :3], np.eye(3), atol=1e-12)
        np.testing.assert_allclose(rows.poses[0][:3, 3], [5, 6, 1.5])
        np.testing.assert_array_equal(rows.traversals, [0, 3])
        np.testing.assert_array_equal(rows.stamps, [0, 1_000_000])

    def test_quaternion_known_rotation(self, tmp_path: Path) -> None:
        # Body-frame pose, 90 degrees about z: q = (cos 45, 0, 0, sin 45) -> yaw = pi / 2.
        c = np.cos(np.pi / 4)
        (tmp_path / "p.csv").write_text(f"a.png,1,2,3,{c},0,0,{c}\n")
        rows = read_pose_csv(tmp_path / "p.csv", ImageFolderConfig(camera_frame="body"))
        assert yaw_of(rows.poses[0]) == pytest.approx(np.pi / 2)
        np.testing.assert_allclose(rows.poses[0][:3, 3], [1, 2, 3])

    def test_camera_from_world_is_inverted(self, tmp_path: Path) -> None:
        # CMU-style header order; T_camera_world translation (1, 0, 0), no rotation:
        # the camera sits at world x = -1.
        (tmp_path / "p.txt").write_text(
            "name qw qx qy qz x y z stamp_us\nimg.jpg 1 0 0 0 1 0 0 77\n"
        )
        config = ImageFolderConfig(camera_frame="body", pose_direction="camera_from_world")
        rows = read_pose_csv(tmp_path / "p.txt", config)
        np.testing.assert_allclose(rows.poses[0][:3, 3], [-1, 0, 0])
        assert rows.stamps[0] == 77

    def test_bad_rows_are_reported_not_raised(self, tmp_path: Path) -> None:
        (tmp_path / "p.csv").write_text(
            "ok.png,0,0,0,1,0,0,0\nshort.png,1,2\nbadq.png,0,0,0,2,0,0,0\nnan.png,x,0,0,1,0,0,0\n"
        )
        rows = read_pose_csv(tmp_path / "p.csv")
        assert rows.names == ["ok.png"]
        reasons = " | ".join(r for _, r in rows.bad)
        assert "3 fields" in reasons and "quaternion norm 2" in reasons
        assert len(rows.bad) == 3

    def test_header_without_pose_columns_raises(self, tmp_path: Path) -> None:
        (tmp_path / "p.csv").write_text("name,x,y,z\na.png,0,0,0\n")
        with pytest.raises(DatasetError, match=r"header lacks column\(s\) \['qw'"):
            read_pose_csv(tmp_path / "p.csv")

    def test_missing_file_raises(self, tmp_path: Path) -> None:
        with pytest.raises(DatasetError, match="pose file not found"):
            read_pose_csv(tmp_path / "none.csv")


class TestImageFolder:
    def test_rgb_stack_round_trip(self, tmp_path: Path) -> None:
        arrays = write_images(tmp_path / "img", 4)
        csv = quat_csv(tmp_path / "poses.csv", [f"img{i}.png" for i in range(4)])
        stack = read_image_folder(tmp_path / "img", csv, tmp_path / "stack", progress=False)
        assert stack.images.shape == (4, 3, 12, 16) and stack.images.dtype == np.uint8
        np.testing.assert_array_equal(stack.images[2], arrays[2].transpose(2, 0, 1))
        np.testing.assert_allclose(stack.xy[:, 0], [0, 1, 2, 3])
        np.testing.assert_array_equal(stack.traversals, [0, 1, 0, 1])
        np.testing.assert_array_equal(stack.places, -1)
        assert stack.session == "img" and stack.bev is None
        assert stack.float_images([0]).max() <= 1.0

    def test_grey_and_resize(self, tmp_path: Path) -> None:
        write_images(tmp_path / "img", 2)
        csv = quat_csv(tmp_path / "p.csv", ["img0.png", "img1.png"], header=False, traversal=False)
        config = ImageFolderConfig(size=(6, 8), grey=True)
        stack = read_image_folder(tmp_path / "img", csv, tmp_path / "s", config, progress=False)
        assert stack.images.shape == (2, 1, 6, 8)
        # A uniform image stays uniform through the grey conversion and the resize:
        # luma of (200, 100, 50) = (299 * 200 + 587 * 100 + 114 * 50) / 1000 = 124.2 -> 124.
        Image.fromarray(np.full((12, 16, 3), (200, 100, 50), np.uint8)).save(
            tmp_path / "img" / "img0.png"
        )
        again = read_image_folder(tmp_path / "img", csv, tmp_path / "s", config, progress=False)
        np.testing.assert_array_equal(again.images[0], 124)

    def test_corrupt_missing_and_odd_sized_images_skipped_by_name(
        self, tmp_path: Path, caplog: pytest.LogCaptureFixture
    ) -> None:
        write_images(tmp_path / "img", 3)
        (tmp_path / "img" / "broken.jpg").write_bytes(b"not a jpeg at all")
        Image.fromarray(rgb(9, 20, 20)).save(tmp_path / "img" / "big.png")
        names = ["img0.png", "broken.jpg", "img1.png", "gone.png", "big.png", "img2.png"]
        csv = quat_csv(tmp_path / "p.csv", names)
        with caplog.at_level(logging.WARNING, logger="toolkit.image.camera"):
            stack = read_image_folder(tmp_path / "img", csv, tmp_path / "s", progress=False)
        assert len(stack) == 3
        np.testing.assert_array_equal(stack.scan_index, [0, 2, 5])  # rows of the pose CSV
        np.testing.assert_allclose(stack.xy[:, 0], [0, 2, 5])
        skipped = {Path(s["path"]).name: s["reason"] for s in stack.meta["skipped"]}
        assert set(skipped) == {"broken.jpg", "gone.png", "big.png"}
        assert "size 20 x 20 differs from 12 x 16" in skipped["big.png"]
        assert "broken.jpg" in caplog.text and "gone.png" in caplog.text
        assert stack.meta["names"] == ["img0.png", "img1.png", "img2.png"]

    def test_up_to_date_stack_is_reused(self, tmp_path: Path) -> None:
        write_images(tmp_path / "img", 2)
        csv = quat_csv(tmp_path / "p.csv", ["img0.png", "img1.png"])
        read_image_folder(tmp_path / "img", csv, tmp_path / "s", progress=False)
        stamp = (tmp_path / "s" / "images.npy").stat().st_mtime_ns
        read_image_folder(tmp_path / "img", csv, tmp_path / "s", progress=False)
        assert (tmp_path / "s" / "images.npy").stat().st_mtime_ns == stamp
        read_image_folder(tmp_path / "img", csv, tmp_path / "s", overwrite=True, progress=False)
        assert (tmp_path / "s" / "images.npy").stat().st_mtime_ns != stamp

    def test_nothing_readable_raises(self, tmp_path: Path) -> None:
        (tmp_path / "img").mkdir()
        csv = quat_csv(tmp_path / "p.csv", ["a.png", "b.png"])
        with pytest.raises(DatasetError, match="none of the 2 listed images is readable"):
            read_image_folder(tmp_path / "img", csv, tmp_path / "s", progress=False)

    def test_missing_folder_raises(self, tmp_path: Path) -> None:
        with pytest.raises(DatasetError, match="image folder not found"):
            read_image_folder(tmp_path / "nope", tmp_path / "p.csv", tmp_path / "s")
