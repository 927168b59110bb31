"""paste_changes on a hand-made posed session: what goes where, deterministic, refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.fixtures.paste import paste_world, write_world
from toolkit.core.errors import ConfigError
from toolkit.core.io import read_json, read_npy
from toolkit.datasets import list_sessions, open_session
from toolkit.truth.paste import PasteConfig, paste_changes, split_scans


@pytest.fixture(scope="module")
def pasted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return paste_world(tmp_path_factory.mktemp("paste"))


def _ids(root: Path, session: str, k: int) -> np.ndarray:
    return read_npy(root / "paste" / session / f"{k:06d}_ids.npy")


def test_sessions_are_written_in_the_input_format(pasted: Path) -> None:
    assert list_sessions("kitti", pasted) == ["live", "map"]
    live, maps = open_session("kitti", pasted, "live"), open_session("kitti", pasted, "map")
    assert len(live) == len(maps) == 3
    # even input scans are the map (x = 0, 2, 4 m), odd ones live (x = 1, 3, 5 m)
    np.testing.assert_allclose(maps.positions[:, 0], [0, 2, 4])
    np.testing.assert_allclose(live.positions[:, 0], [1, 3, 5])
    meta = read_json(pasted / "paste.json")
    assert [o["side"] for o in meta["objects"]] == ["added", "removed"]
    assert all(o["scans"] == 3 for o in meta["objects"])


def test_added_objects_only_in_live_removed_only_in_map(pasted: Path) -> None:
    meta = read_json(pasted / "paste.json")
    added, removed = (o["id"] for o in meta["objects"])
    live, maps = open_session("kitti", pasted, "live"), open_session("kitti", pasted, "map")
    for k in range(3):
        live_ids, map_ids = _ids(pasted, "live", k), _ids(pasted, "map", k)
        assert len(live_ids) == len(live[k].points) and len(map_ids) == len(maps[k].points)
        assert set(np.unique(live_ids)) == {0, added}
        assert set(np.unique(map_ids)) == {0, removed}
        gone = read_npy(pasted / "paste" / "live" / f"{k:06d}_removed.npy")
        assert len(gone) and set(np.unique(gone[:, 3])) == {removed}


def test_pasted_points_stand_where_the_object_was_placed(pasted: Path) -> None:
    obj = read_json(pasted / "paste.json")["objects"][0]
    live = open_session("kitti", pasted, "live")
    for k in range(3):
        world = live[k].world_xyz()[_ids(pasted, "live", k) > 0]
        footprint = np.hypot(*obj["size_m"][:2]) / 2 + 0.1  # + the splat
        assert np.hypot(world[:, 0] - obj["x_m"], world[:, 1] - obj["y_m"]).max() <= footprint
        height = world[:, 2] - obj["ground_z_m"]
        assert height.min() >= 0.25 - 0.1 and height.max() <= obj["size_m"][2] + 0.1  # splat


def test_deterministic_from_the_seed(pasted: Path, tmp_path: Path) -> None:
    again = paste_world(tmp_path / "a")
    for k in range(3):
        assert (again / f"live/velodyne/{k:06d}.bin").read_bytes() == (
            pasted / f"live/velodyne/{k:06d}.bin"
        ).read_bytes()
    other = read_json(paste_world(tmp_path / "b", seed=5) / "paste.json")["objects"]
    assert other != read_json(pasted / "paste.json")["objects"]


def test_a_rerun_reuses_the_paste_and_new_scans_rebuild_it(tmp_path: Path) -> None:
    root = write_world(tmp_path / "in", scans=4)
    first = paste_changes(root, tmp_path / "out", config=PasteConfig(added=1, removed=1))
    scan = tmp_path / "out" / "live" / "velodyne" / "000000.bin"
    stamp = scan.stat().st_mtime_ns
    again = paste_changes(root, tmp_path / "out", config=PasteConfig(added=1, removed=1))
    assert again == first and scan.stat().st_mtime_ns == stamp  # reused, not rewritten
    write_world(tmp_path / "in", scans=4)  # the input rewritten: stale, rebuilt
    paste_changes(root, tmp_path / "out", config=PasteConfig(added=1, removed=1))
    assert scan.stat().st_mtime_ns != stamp
    with pytest.raises(ConfigError, match="different configuration"):
        paste_changes(root, tmp_path / "out", config=PasteConfig(seed=1, added=1, removed=1))


def test_refusals(tmp_path: Path) -> None:
    root = write_world(tmp_path / "in", scans=4)
    with pytest.raises(ConfigError, match="inside"):
        paste_changes(root, root / "out")
    with pytest.raises(ConfigError, match="both map and live"):
        paste_changes(root, tmp_path / "o", map_scans=[0, 1], live_scans=[1, 2])
    with pytest.raises(ConfigError, match=r"out of range: the session has 4 scans"):
        paste_changes(root, tmp_path / "o", map_scans=[0, 9])
    with pytest.raises(ConfigError, match="choose a session"):
        paste_changes(root, tmp_path / "o", session="nope")
    with pytest.raises(ConfigError, match="added \\+ removed"):
        PasteConfig(added=0, removed=0)
    assert split_scans(5, None, None) == ([0, 2, 4], [1, 3])
