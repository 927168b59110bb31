"""DescriptorIndex: exact and IVF search, metric conventions, save/load, errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from retrieval.index import (
    DescriptorIndex,
    IndexConfig,
    build_index,
    default_nlist,
    resolve_kind,
)
from toolkit.core.config import from_dict
from toolkit.core.errors import ConfigError, DatasetError


def unit_vectors(n: int, dim: int, seed: int = 0) -> np.ndarray:
    x = np.random.default_rng(seed).standard_normal((n, dim)).astype(np.float32)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def identity_poses(n: int) -> np.ndarray:
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = np.arange(n)
    return poses


def make(x: np.ndarray, **config: object) -> DescriptorIndex:
    n = len(x)
    return build_index(
        x, identity_poses(n), np.arange(n) % 3, from_dict(IndexConfig, config), session="map"
    )


class TestSearch:
    @pytest.mark.parametrize("metric", ["l1", "l2", "ip"])
    @pytest.mark.parametrize("kind", ["flat", "ivf"])
    def test_database_item_retrieves_itself_first(self, metric: str, kind: str) -> None:
        x = unit_vectors(2000, 32)
        index = make(x, metric=metric, kind=kind)
        assert index.kind == kind
        d, i = index.search(x[:200], 5)
        assert d.shape == (200, 5) and i.shape == (200, 5)
        assert d.dtype == np.float32 and i.dtype == np.int64
        np.testing.assert_array_equal(i[:, 0], np.arange(200))
        np.testing.assert_allclose(d[:, 0], 0.0, atol=1e-5)
        assert (np.diff(d, axis=1) >= -1e-6).all()  # ascending distances under every metric

    def test_known_distances_per_metric(self) -> None:
        # Database e1 = (1, 0), e2 = (0, 1); query q = (0.6, 0.8) (unit length).
        # L1:  |q - e1| = 0.4 + 0.8 = 1.2,  |q - e2| = 0.6 + 0.2 = 0.8
        # L2:  sqrt(0.16 + 0.64) = 0.894427, sqrt(0.36 + 0.04) = 0.632456 (not squared)
        # ip:  1 - 0.6 = 0.4, 1 - 0.8 = 0.2
        db = np.array([[1.0, 0.0], [0.0, 1.0]], np.float32)
        q = np.array([[0.6, 0.8]], np.float32)
        expected = {"l1": [0.8, 1.2], "l2": [0.632456, 0.894427], "ip": [0.2, 0.4]}
        for metric, dist in expected.items():
            d, i = make(db, metric=metric, kind="flat").search(q, 2)
            np.testing.assert_array_equal(i, [[1, 0]])
            np.testing.assert_allclose(d, [dist], rtol=1e-5)

    @settings(max_examples=25, deadline=None)
    @given(st.integers(1, 40), st.integers(1, 8), st.integers(0, 10_000))
    def test_flat_l1_matches_brute_force(self, n: int, k: int, seed: int) -> None:
        rng = np.random.default_rng(seed)
        db = rng.random((n, 6)).astype(np.float32)
        q = rng.random((3, 6)).astype(np.float32)
        d, i = make(db, kind="flat").search(q, k)
        brute = np.abs(q[:, None] - db[None]).sum(-1)
        kk = min(k, n)
        assert d.shape == (3, kk)
        np.testing.assert_allclose(d, np.sort(brute, axis=1)[:, :kk], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(np.take_along_axis(brute, i, 1), d, rtol=1e-5, atol=1e-5)

    def test_k_beyond_the_database_is_clamped(self) -> None:
        d, i = make(unit_vectors(4, 8), kind="flat").search(unit_vectors(2, 8, 1), 10)
        assert d.shape == (2, 4) and sorted(i[0]) == [0, 1, 2, 3]

    def test_ivf_missing_neighbours_are_minus_one_and_inf(self) -> None:
        # nprobe = 1 of 16 lists holds ~60 of 1000 items: asking for 500 leaves slots empty.
        x = unit_vectors(1000, 16)
        d, i = make(x, kind="ivf", nlist=16, nprobe=1).search(x[:3], 500)
        assert (i == -1).any()
        assert np.isinf(d[i == -1]).all() and np.isfinite(d[i >= 0]).all()

    def test_wrong_dim_raises(self) -> None:
        index = make(unit_vectors(10, 8), kind="flat")
        with pytest.raises(ValueError, match="dim 7, the index holds dim 8"):
            index.search(np.zeros((2, 7), np.float32), 1)
        with pytest.raises(ValueError, match=r"non-empty \[N, dim\]"):
            index.search(np.zeros(8, np.float32), 1)
        with pytest.raises(ValueError, match="k must be >= 1"):
            index.search(np.zeros((1, 8), np.float32), 0)

    def test_nan_descriptors_raise(self) -> None:
        x = unit_vectors(10, 4)
        x[3, 1] = np.nan
        with pytest.raises(ValueError, match="NaN or infinite"):
            make(x)


class TestKind:
    def test_auto_switches_to_ivf_at_the_threshold(self) -> None:
        config = IndexConfig(kind="auto", ivf_min_size=100)
        assert resolve_kind(config, 99) == "flat"
        assert resolve_kind(config, 100) == "ivf"
        assert make(unit_vectors(99, 8), kind="auto", ivf_min_size=100).kind == "flat"
        assert make(unit_vectors(400, 8), kind="auto", ivf_min_size=100).kind == "ivf"

    def test_default_nlist(self) -> None:
        # 4 sqrt(100000) = 1264.9 -> 1264; 100000 // 39 = 2564 does not bind.
        assert default_nlist(100_000) == 1264
        # 4 sqrt(1000) = 126; 1000 // 39 = 25 binds; tiny databases get one list.
        assert default_nlist(1000) == 25
        assert default_nlist(10) == 1

    def test_too_many_lists_raise(self) -> None:
        with pytest.raises(ConfigError, match="nlist=50 needs at least 50 items"):
            make(unit_vectors(20, 4), kind="ivf", nlist=50)

    def test_bad_config_values_raise(self) -> None:
        with pytest.raises(ConfigError, match="IndexConfig.nprobe must be an integer >= 1"):
            from_dict(IndexConfig, {"nprobe": 0})
        with pytest.raises(ConfigError, match="must be one of"):
            from_dict(IndexConfig, {"metric": "cosine"})


class TestMetadata:
    def test_items_keep_their_pose_place_and_source(self) -> None:
        x = unit_vectors(6, 4)
        poses = identity_poses(6)
        index = build_index(
            x,
            poses,
            np.array([0, 0, 1, 1, -1, 2]),
            IndexConfig(kind="flat"),
            session=["b", "a", "b", "a", "b", "b"],
            image_index=np.array([10, 11, 12, 13, 14, 15]),
            stamps=np.arange(6) * 100,
            traversals=np.array([0, 0, 1, 1, 2, 2]),
        )
        assert index.session_names == ("a", "b")
        assert index.item_sessions.tolist() == ["b", "a", "b", "a", "b", "b"]
        np.testing.assert_array_equal(index.sessions, [1, 0, 1, 0, 1, 1])
        np.testing.assert_array_equal(index.xy[:, 0], np.arange(6))
        _, i = index.search(x[[2]], 1)
        assert index.places[i[0, 0]] == 1 and index.image_index[i[0, 0]] == 12

    def test_length_mismatch_raises(self) -> None:
        with pytest.raises(ValueError, match=r"places must have shape \[5\]"):
            build_index(unit_vectors(5, 4), identity_poses(5), np.zeros(4), IndexConfig())
        with pytest.raises(ValueError, match=r"poses must be \[5, 4, 4\]"):
            build_index(unit_vectors(5, 4), identity_poses(4), np.zeros(5), IndexConfig())


class TestSaveLoad:
    @pytest.mark.parametrize("kind", ["flat", "ivf"])
    def test_round_trip_gives_identical_results(self, tmp_path: Path, kind: str) -> None:
        x = unit_vectors(800, 16)
        index = make(x, kind=kind, nprobe=3)
        index.header["descriptor"] = {"checkpoint": "run/best.safetensors"}
        queries = unit_vectors(50, 16, seed=7)
        d0, i0 = index.search(queries, 10)
        index.save(tmp_path / "idx")
        again = DescriptorIndex.load(tmp_path / "idx")
        d1, i1 = again.search(queries, 10)
        np.testing.assert_array_equal(i0, i1)
        np.testing.assert_array_equal(d0, d1)
        assert again.kind == kind and again.config == index.config
        assert again.header["descriptor"] == {"checkpoint": "run/best.safetensors"}
        for name in ("poses", "places", "sessions", "image_index", "stamps", "traversals"):
            np.testing.assert_array_equal(getattr(again, name), getattr(index, name))
        assert again.session_names == ("map",)

    def test_header_is_plain_json_and_no_pickle(self, tmp_path: Path) -> None:
        make(unit_vectors(10, 4), kind="flat").save(tmp_path)
        head = json.loads((tmp_path / "header.json").read_text())
        assert head["kind"] == "flat" and head["metric"] == "l1" and head["count"] == 10
        for npy in tmp_path.glob("*.npy"):
            np.load(npy, allow_pickle=False)  # raises if any array needed pickling

    def test_load_overrides_nprobe(self, tmp_path: Path) -> None:
        make(unit_vectors(800, 8), kind="ivf", nlist=20, nprobe=2).save(tmp_path)
        assert DescriptorIndex.load(tmp_path).index.nprobe == 2
        assert DescriptorIndex.load(tmp_path, nprobe=7).index.nprobe == 7

    def test_incomplete_folder_raises(self, tmp_path: Path) -> None:
        make(unit_vectors(10, 4), kind="flat").save(tmp_path)
        (tmp_path / "header.json").unlink()
        with pytest.raises(DatasetError, match="mixed descriptor index: header.json is missing"):
            DescriptorIndex.load(tmp_path)
        (tmp_path / "manifest.json").unlink()
        with pytest.raises(DatasetError, match="not a complete descriptor index"):
            DescriptorIndex.load(tmp_path)

    def test_version_mismatch_raises(self, tmp_path: Path) -> None:
        from toolkit.core.io import read_json, write_json
        from toolkit.core.runfolder import open_run

        index = make(unit_vectors(10, 4), kind="flat")
        index.save(tmp_path)
        with open_run(
            tmp_path, "descriptor index", read_json(tmp_path / "manifest.json")["key"]
        ) as run:
            run.begin()
            write_json(tmp_path / "header.json", {**index.file_header(), "version": 99})
            run.commit()
        with pytest.raises(DatasetError, match="index version 99"):
            DescriptorIndex.load(tmp_path)


def test_faiss_loader_logs_nothing_at_info_level() -> None:
    """Regression: every ``mapdiag detect`` / ``index`` logged INFO lines with a
    ModuleNotFoundError for each CPU-specific faiss build its loader tried."""
    import subprocess
    import sys

    code = (
        "import logging, numpy as np\n"
        "logging.basicConfig(level=logging.INFO)\n"
        "from retrieval.index import build_index\n"
        "x = np.eye(4, dtype=np.float32)\n"
        "build_index(x, np.tile(np.eye(4), (4, 1, 1)), np.arange(4)).search(x, 1)\n"
    )
    root = Path(__file__).resolve().parents[2]
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=root
    )
    assert done.returncode == 0, done.stderr
    assert "faiss.loader" not in done.stderr and "ModuleNotFoundError" not in done.stderr
