"""recall@N: hand-computed cases, monotonicity, exclusions, rendering."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from retrieval.evaluate import (
    Exclusion,
    default_exclusion,
    plot_recall_curves,
    recall_at_n,
    render_recall_table,
)

# Database on the x axis at 0, 10, 20, 30 m; queries at 0, 21 and 100 m.
DB = np.array([[0.0, 0], [10, 0], [20, 0], [30, 0]])
QUERIES = np.array([[0.0, 0], [21, 0], [100, 0]])
RETRIEVED = np.array([[1, 0, 2], [0, 3, 2], [0, 1, 2]])


class TestKnownValues:
    def test_hand_computed_small_case(self) -> None:
        # r = 2 m: q0's positive (item 0) comes 2nd, q1's (item 2, 1 m off) 3rd; q2 has no
        # database item within 2 m and is left out -> recall@1..3 = 0/2, 1/2, 2/2.
        # r = 15 m: q0 hits at rank 1 (item 1, 10 m), q1 at rank 2 (item 3, 9 m), q2 still
        # has no positive (nearest 70 m) -> 1/2, 2/2, 2/2.
        res = recall_at_n(QUERIES, RETRIEVED, DB, radii_m=(2, 15), n_max=3)
        np.testing.assert_allclose(res.values, [[0, 0.5, 1], [0.5, 1, 1]])
        assert res.at(2, 2) == 0.5 and res.recall[15.0][1] == 0.5
        assert res.protocol.without_positive == (1, 1) and res.protocol.queries == 3

    def test_counting_queries_without_positive(self) -> None:
        # Same case, q2 in the denominator: every recall is (hits) / 3.
        res = recall_at_n(
            QUERIES, RETRIEVED, DB, radii_m=(2, 15), n_max=3, count_queries_without_positive=True
        )
        np.testing.assert_allclose(res.values, [[0, 1 / 3, 2 / 3], [1 / 3, 2 / 3, 2 / 3]])

    def test_perfect_retrieval_scores_one(self) -> None:
        rng = np.random.default_rng(0)
        db = rng.random((50, 2)) * 100
        q = db[rng.integers(0, 50, 20)] + rng.normal(0, 0.5, (20, 2))
        nearest = np.linalg.norm(q[:, None] - db[None], axis=2).argsort(axis=1)[:, :25]
        res = recall_at_n(q, nearest, db)
        np.testing.assert_array_equal(res.values, 1.0)

    def test_short_lists_count_missing_ranks_as_misses(self) -> None:
        # Two candidates per query, n_max 4: recall@3 and @4 equal recall@2.
        res = recall_at_n(QUERIES, RETRIEVED[:, :2], DB, radii_m=(2,), n_max=4)
        np.testing.assert_allclose(res.values, [[0, 0.5, 0.5, 0.5]])
        assert res.protocol.retrieved_per_query == 2

    def test_recall_can_fall_with_radius_when_no_positive_queries_are_left_out(self) -> None:
        # The documented caveat: q1 (x = 6) has no item within 2 m but one within 5 m, which
        # it misses; q0 hits at 2 m. 2 m: 1/1; 5 m: 1/2 (a fixed denominator gives 1/2, 1/2).
        db = np.array([[0.0, 0], [10, 0]])
        q = np.array([[0.0, 0], [6, 0]])
        ret = np.array([[0, 1], [0, 0]])
        left_out = recall_at_n(q, ret, db, radii_m=(2, 5), n_max=1)
        counted = recall_at_n(
            q, ret, db, radii_m=(2, 5), n_max=1, count_queries_without_positive=True
        )
        np.testing.assert_allclose(left_out.values[:, 0], [1.0, 0.5])
        np.testing.assert_allclose(counted.values[:, 0], [0.5, 0.5])

    def test_no_counted_query_is_nan(self) -> None:
        res = recall_at_n(np.array([[100.0, 0]]), np.array([[0]]), DB, radii_m=(2,), n_max=1)
        assert np.isnan(res.values).all()


@settings(max_examples=60, deadline=None)
@given(
    st.integers(1, 12),
    st.integers(1, 30),
    st.integers(1, 10),
    st.booleans(),
    st.integers(0, 2**31 - 1),
)
def test_monotone_in_n_and_radius(q: int, d: int, m: int, count: bool, seed: int) -> None:
    rng = np.random.default_rng(seed)
    db = rng.random((d, 2)) * 40
    qs = rng.random((q, 2)) * 40
    ret = rng.integers(-1, d, size=(q, m))
    res = recall_at_n(
        qs, ret, db, radii_m=(2, 5, 10, 25), n_max=8, count_queries_without_positive=count
    )
    v = res.values
    ok = ~np.isnan(v)
    assert ((v[ok] >= 0) & (v[ok] <= 1)).all()
    for row in v:  # non-decreasing in N
        finite = row[~np.isnan(row)]
        assert (np.diff(finite) >= -1e-12).all()
    if count:  # fixed denominator: non-decreasing in the radius too
        assert (np.diff(v, axis=0) >= -1e-12).all()


class TestExclusion:
    def test_same_traversal_items_neither_retrieved_nor_positive(self) -> None:
        # Query (traversal 0) at 0 m; item 0 at 0 m (traversal 0), item 1 at 5 m (traversal 1).
        # Excluding the own traversal leaves no item within 2 m: the query has no positive.
        db = np.array([[0.0, 0], [5, 0]])
        q = np.array([[0.0, 0]])
        ret = np.array([[0, 1]])
        plain = recall_at_n(q, ret, db, radii_m=(2, 10), n_max=1)
        excl = Exclusion.same_traversal(np.array([0]), np.array([0, 1]))
        res = recall_at_n(q, ret, db, radii_m=(2, 10), n_max=1, exclusion=excl)
        np.testing.assert_allclose(plain.values[:, 0], [1.0, 1.0])
        assert np.isnan(res.values[0, 0]) and res.values[1, 0] == 1.0  # item 1 moved up
        assert res.protocol.without_positive == (1, 0)
        assert "own traversal" in res.protocol.exclusion

    def test_time_window(self) -> None:
        # Stamps 0 s (query), 3 s and 30 s (items); a 10 s window drops item 0 only.
        excl = Exclusion.time_window(np.array([0]), np.array([3_000_000, 30_000_000]), 10.0)
        mask = excl.excluded(np.array([0]), np.array([[0, 1, -1]]))
        np.testing.assert_array_equal(mask, [[True, False, False]])

    def test_default_exclusion_by_session(self) -> None:
        same = default_exclusion("s1", np.array([2]), ["s1", "s1", "s2"], np.array([2, 1, 2]))
        np.testing.assert_array_equal(
            same.excluded(np.array([0]), np.array([[0, 1, 2]])), [[True, False, False]]
        )
        other = default_exclusion("s3", np.array([2]), ["s1", "s2"], np.array([2, 2]))
        assert other.query_groups is None and other.description.startswith("none")


class TestErrors:
    def test_bad_inputs_raise(self) -> None:
        with pytest.raises(ValueError, match=r"retrieved must be \[3, M\]"):
            recall_at_n(QUERIES, RETRIEVED[:2], DB)
        with pytest.raises(ValueError, match="positive and increasing"):
            recall_at_n(QUERIES, RETRIEVED, DB, radii_m=(5, 2))
        with pytest.raises(ValueError, match="outside the database of 4"):
            recall_at_n(QUERIES, RETRIEVED + 2, DB)
        with pytest.raises(ValueError, match="n_max must be >= 1"):
            recall_at_n(QUERIES, RETRIEVED, DB, n_max=0)


class TestRendering:
    def test_table_shows_numbers_and_protocol(self) -> None:
        a = recall_at_n(QUERIES, RETRIEVED, DB, radii_m=(2, 15), n_max=3, name="learned")
        b = recall_at_n(QUERIES, RETRIEVED[:, ::-1], DB, radii_m=(2, 15), n_max=3, name="raw")
        text = render_recall_table([a, b], ns=(1, 3))
        assert "learned" in text and "raw" in text and "r = 15 m" in text
        row = next(line for line in text.splitlines() if line.startswith("learned"))
        assert row.split() == ["learned", "|", "0.0", "100.0", "|", "50.0", "100.0"]
        assert "left out in the denominator" in text and "1 at 2 m" in text
        assert "exclusion: none" in text

    def test_json_form(self) -> None:
        d = recall_at_n(QUERIES, RETRIEVED, DB, radii_m=(2,), n_max=3, name="x").to_dict()
        assert d["recall"] == {"2": [0.0, 0.5, 1.0]} and d["protocol"]["without_positive"] == [1]

    def test_plot_writes_a_png(self, tmp_path: Path) -> None:
        res = recall_at_n(QUERIES, RETRIEVED, DB, radii_m=(2, 15), n_max=3, name="learned")
        fig = plot_recall_curves([res], tmp_path / "recall.png")
        assert len(fig.axes) == 2
        assert (tmp_path / "recall.png").read_bytes()[:4] == b"\x89PNG"
