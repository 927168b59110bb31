"""The DUFOMap peer's detect step (diagnosis.change.dufomap_detect): raw scans out of reach
are named, and the tiny world end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from diagnosis.change.dufomap import DufomapConfig
from diagnosis.change.dufomap_detect import detect_dufomap, raw_sessions
from toolkit.core.errors import ConfigError


def test_raw_scans_out_of_reach_are_named(
    tiny_world: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Stacks whose dataset was moved away: the error names the dataset the stacks record
    and what to do."""
    from toolkit.image.preprocess import PreprocessResult, open_stacks

    stacks = open_stacks(tiny_world / "stacks" / "cpu")
    live = next(s for s in stacks.stacks if s != stacks.map_session)
    _, fmt = stacks.source
    moved = property(lambda self: (tmp_path / "moved", fmt))
    monkeypatch.setattr(PreprocessResult, "source", moved)
    with pytest.raises(ConfigError, match=r"cannot read session .*put the dataset back"):
        raw_sessions(stacks, stacks.map_session, live)
    with pytest.raises(ConfigError, match="no stack of session 'nope'"):
        raw_sessions(stacks, "nope", live)


@pytest.mark.slow
def test_tiny_world_end_to_end_beats_random(tiny_world: Path, tmp_path: Path) -> None:
    """detect_dufomap on the tiny world's stacks: a detection folder that the project's
    scoring reads unchanged, well above random at cell level; a rerun reads it back."""
    from diagnosis.change.detect import Detection, LiveConfig
    from diagnosis.score.scoring import score_detection, truths_for
    from toolkit.image.preprocess import open_stacks

    stacks = open_stacks(tiny_world / "stacks" / "cpu")
    live = next(s for s in stacks.stacks if s != stacks.map_session)
    cfg = DufomapConfig(resolution_m=0.3, inflate_hits_m=0.6, map_every=6, live_every=6, threads=2)
    out = tmp_path / "det"
    det = detect_dufomap(stacks, live, out=out, config=cfg, live=LiveConfig(every=4, max_images=8))
    assert det.maps.shape[1:] == (256, 256)  # the 0.3 m evaluation grid of the 76.8 m window
    assert det.meta["seconds_per_image"] > 0 and det.meta["integrated"]["map"] > 0
    truths = truths_for(stacks, stacks.map_session, live, det.image_ids, "exact", progress=False)
    scores = score_detection(Detection.load(out), truths)
    assert scores["cell"]["map"] > 2.0 * scores["random"]["map"]
    assert scores["region"]["windows"] == det.values.size
    again = detect_dufomap(
        stacks, live, out=out, config=cfg, live=LiveConfig(every=4, max_images=8)
    )
    np.testing.assert_array_equal(again.maps, det.maps)
