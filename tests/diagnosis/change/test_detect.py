"""diagnosis.change.detect: the detection step and its folder."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest


def test_a_mask_side_larger_than_the_images_is_refused_before_the_folder(tmp_path: Path) -> None:
    """Regression: ``detect --preset paper --wfm-mask-side 500`` on 128 px images clipped
    every window to the whole image: every change map constant, exit 0."""
    from diagnosis.change.detect import DetectConfig, detect
    from diagnosis.change.wfm import wfm_preset
    from toolkit.core.errors import ConfigError

    config = DetectConfig(wfm=wfm_preset("paper", mask_side=500))
    stack = SimpleNamespace(shape=(1, 128, 128), path=tmp_path / "live")
    out = tmp_path / "det"
    with pytest.raises(ConfigError, match=r"--wfm-mask-side .* at most the image side, 128 px"):
        detect(None, stack, config, out)  # type: ignore[arg-type]
    assert not out.exists()
    detect_config = DetectConfig(wfm=wfm_preset("paper", mask_side=128))
    assert detect_config.wfm.mask_side == 128  # the image side itself is allowed
