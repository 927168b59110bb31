from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from toolkit.core.errors import DatasetError
from toolkit.image.places import PlaceConfig, PlaceTable, boundary_distance, cell_of


class TestCells:
    def test_known_cells(self) -> None:
        # floor(x / 40): 39.9 -> 0, 40 -> 1, -0.1 -> -1; the origin shifts the grid.
        cfg = PlaceConfig()
        xy = np.array([[39.9, 0.0], [40.0, -0.1], [-0.1, 80.0]])
        assert cell_of(xy, cfg).tolist() == [[0, 0], [1, -1], [-1, 2]]
        shifted = PlaceConfig(origin_x_m=10.0, origin_y_m=-5.0)
        assert cell_of(np.array([[9.9, -5.0]]), shifted).tolist() == [[-1, 0]]

    def test_boundary_distance(self) -> None:
        # (1, 30) in a 40 m cell: 1 m from x=0, 10 m from y=40 -> 1 m.
        cfg = PlaceConfig()
        assert boundary_distance(np.array([[1.0, 30.0], [20.0, 20.0]]), cfg).tolist() == [1.0, 20.0]

    def test_bad_config(self) -> None:
        with pytest.raises(ValueError, match="cell_m"):
            PlaceConfig(cell_m=0)
        with pytest.raises(ValueError, match="min_images"):
            PlaceConfig(min_images=0)


class TestPlaceTable:
    def test_classes_need_min_images(self) -> None:
        cfg = PlaceConfig(min_images=2)
        xy = np.array([[1, 1], [2, 2], [-50, 3], [-45, 10], [100, 100]], dtype=float)
        table = PlaceTable.build(xy, cfg)
        # cells (-2, 0) and (0, 0) have two images each; (2, 2) only one.
        assert table.cells.tolist() == [[-2, 0], [0, 0]]
        assert table.labels(xy).tolist() == [1, 1, 0, 0, -1]
        assert table.centers.tolist() == [[-60.0, 20.0], [20.0, 20.0]]

    def test_no_class_is_an_error(self) -> None:
        with pytest.raises(DatasetError, match="no 40.0 m cell holds 5 map images"):
            PlaceTable.build(np.zeros((3, 2)), PlaceConfig(min_images=5))

    def test_save_load_round_trip(self, tmp_path) -> None:
        table = PlaceTable.build(
            np.array([[0, 0], [1, 1], [90, -90], [95, -85]], float), PlaceConfig(min_images=2)
        )
        path = table.save(tmp_path / "places.csv")
        loaded = PlaceTable.load(path)
        assert loaded.config == table.config
        assert np.array_equal(loaded.cells, table.cells)
        assert np.array_equal(loaded.counts, table.counts)

    def test_load_errors_name_the_file(self, tmp_path) -> None:
        with pytest.raises(DatasetError, match="places.csv: place table not found"):
            PlaceTable.load(tmp_path / "places.csv")
        (tmp_path / "bad.csv").write_text("place,ix\n0,1\n")
        with pytest.raises(DatasetError, match="bad.csv: not a mapdiag place table"):
            PlaceTable.load(tmp_path / "bad.csv")

    @given(st.lists(st.tuples(st.floats(-500, 500), st.floats(-500, 500)), min_size=1, max_size=60))
    def test_labels_agree_with_a_dictionary_lookup(self, points) -> None:
        xy = np.array(points, dtype=float)
        table = PlaceTable.build(xy, PlaceConfig(min_images=1))
        lookup = {tuple(c): k for k, c in enumerate(table.cells.tolist())}
        expected = [lookup.get(tuple(c), -1) for c in cell_of(xy, table.config).tolist()]
        assert table.labels(xy).tolist() == expected
        far = xy + 10_000.0
        assert (table.labels(far) == -1).all()
