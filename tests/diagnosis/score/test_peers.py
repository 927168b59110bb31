"""Peers in the protocol (diagnosis.score.peers): the reference-over-peer ratios on hand-made
truths with known APs, a peer detection's figures, and the timing helper."""

from __future__ import annotations

import numpy as np

from diagnosis.change.detect import Detection
from diagnosis.score.peers import peer_figures, render_versus, seconds_per_image, versus
from diagnosis.score.protocol import ProtocolConfig, baselines_for
from tests.fixtures.truth import truth

CONFIG = ProtocolConfig(resamples=50)


def _world(n: int = 6) -> tuple[list, np.ndarray, np.ndarray]:
    """``n`` 8 x 8 truths, two changed cells each among four occupied ones (live side: the
    'added' cells); a perfect map (AP 1) and one ranking both changed cells last, tied (one
    block at ranks 3-4 holding both: precision 2/4 at recall 1 -> AP 1/2)."""
    truths, good, bad = [], [], []
    for _ in range(n):
        changed = np.zeros((8, 8), dtype=bool)
        occupied = np.zeros((8, 8), dtype=bool)
        occupied[0, :4] = True
        changed[0, :2] = True
        truths.append(truth(changed, occupied))
        g = np.zeros((8, 8), dtype=np.float32)
        g[0, :2] = 1.0
        b = np.zeros((8, 8), dtype=np.float32)
        b[0, 2:4] = 1.0
        b[0, :2] = -1.0
        good.append(g)
        bad.append(b)
    return truths, np.stack(good), np.stack(bad)


def test_versus_known_ratio_and_sides() -> None:
    truths, good, bad = _world()
    vs = versus(good, bad, truths, CONFIG)
    assert set(vs) == {"all", "added", "removed"}
    # AP 1 over AP 1/2 on every image: 2 exactly, and every resample agrees.
    assert np.isclose(vs["all"]["value"], 2.0)
    assert np.isclose(vs["all"]["low"], 2.0) and np.isclose(vs["all"]["high"], 2.0)
    assert np.isclose(vs["added"]["value"], 2.0)
    assert np.isnan(vs["removed"]["value"])  # no changed cell the live scan leaves empty
    assert np.isclose(versus(bad, good, truths, CONFIG)["all"]["value"], 0.5)


def test_peer_figures_scores_a_peer_on_a_finer_grid() -> None:
    truths, good, bad = _world()
    fine = np.repeat(np.repeat(good, 2, axis=1), 2, axis=2)  # 16 x 16: twice the image's side
    windows = np.array([[[0, 0, 2, 4], [4, 4, 4, 4]]] * len(truths), dtype=np.int64)  # image px
    det = Detection(
        maps=fine, image_ids=np.arange(len(truths)), windows=windows * 2,
        ranks=np.zeros((len(truths), 2), np.int64), entropy=np.zeros((len(truths), 2)),
        probs=np.zeros((len(truths), 2)), values=np.array([[1.0, 0.0]] * len(truths)),
        active=np.ones((len(truths), 2), bool), mode="keep", meta={"seconds_per_image": 0.5},
    )  # fmt: skip
    base = baselines_for({"flat": np.zeros_like(good), "bad": bad}, truths)
    fig = peer_figures(det, truths, base, 8, references={"mapdiag": bad}, config=CONFIG)
    assert np.isclose(fig["cell"]["all"]["map"], 1.0)  # the fine map resamples onto the truth
    assert fig["seconds_per_image"] == 0.5
    assert np.isclose(fig["versus"]["mapdiag"]["all"]["value"], 0.5)
    assert fig["region"]["windows"] == 2 * len(truths)
    assert "mapdiag / peer cell AP: all 0.50 [0.50, 0.50]" in render_versus("peer", fig)


def test_seconds_per_image_times_a_count_of_images() -> None:
    seen: list[int] = []
    s = seconds_per_image(lambda ids: seen.append(len(ids)), np.arange(40), count=16)
    assert seen == [16] and s >= 0.0
