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
def test_cli_detect_method_dufomap_then_score(
    tiny_world: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The tiny world end to end: ``mapdiag detect --method dufomap`` needs no checkpoint and
    writes a detection folder that ``mapdiag score`` and the library's scoring read unchanged,
    well above random at cell level; a rerun reads it back; a --dufomap-* flag without the
    method is refused by name."""
    from diagnosis.change.detect import Detection, LiveConfig
    from diagnosis.cli import main
    from diagnosis.score.scoring import score_detection, truths_for
    from toolkit.image.preprocess import open_stacks

    stacks = tiny_world / "stacks" / "cpu"
    out = tmp_path / "det"
    small = ["--live-every", "4", "--live-max-images", "8", "--dufomap-map-every", "8",
             "--dufomap-live-every", "8", "--dufomap-resolution-m", "0.3", "--no-progress"]  # fmt: skip
    live = "2012-03-31"
    rc = main(
        ["detect", str(stacks), "--live", live, "--method", "dufomap", "--out", str(out), *small]
    )
    assert rc == 0
    assert "dufomap: 8 change maps of 2012-03-31 (map 2012-01-22)" in capsys.readouterr().out
    assert main(["score", str(out), "--stacks", str(stacks), "--truth", "exact"]) == 0
    assert "no localizer (a peer) on 8 live images" in capsys.readouterr().out
    det = Detection.load(out)
    assert det.maps.shape[1:] == (256, 256)  # the 0.3 m evaluation grid of the 76.8 m window
    assert det.meta["seconds_per_image"] > 0 and det.meta["integrated"]["map"] > 0
    result = open_stacks(stacks)
    truths = truths_for(
        result, result.map_session, live, det.image_ids, "exact", cache=out, progress=False
    )
    scores = score_detection(det, truths)
    assert scores["cell"]["map"] > 2.0 * scores["random"]["map"]
    assert scores["region"]["windows"] == det.values.size
    cfg = DufomapConfig(resolution_m=0.3, map_every=8, live_every=8)
    again = detect_dufomap(
        result, live, out=out, config=cfg, live=LiveConfig(every=4, max_images=8)
    )
    np.testing.assert_array_equal(again.maps, det.maps)
    rc = main(["detect", str(stacks), "--live", live, "--out", str(tmp_path / "x"), *small[4:6]])
    assert rc == 2
    assert "--dufomap-map-every does nothing" in capsys.readouterr().err
