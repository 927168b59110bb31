from __future__ import annotations

import numpy as np
import pytest
import torch

from diagnosis.fusion import FusionConfig
from diagnosis.wfm import WFMConfig, detect_wfm, wfm_windows
from tests.diagnosis.fakes import StaticFractionLocalizer, scene


def test_change_map_is_high_on_the_changed_block() -> None:
    loc = StaticFractionLocalizer()
    image = scene(changed=(2, 2, 6, 6))
    cfg = WFMConfig(windows=64, mask_side=5, fusion=FusionConfig(evidence="rank"))
    out = detect_wfm(loc, image, np.array([0]), cfg)
    m = out.maps[0]
    inside = m[2:8, 2:8].mean()
    outside = torch.cat([m[10:, :].flatten(), m[:, 10:].flatten()]).mean()
    assert inside > 2 * outside
    assert out.queries.ranks.shape == (1, 64) and out.values.shape == (1, 64)


def test_windows_depend_on_image_id_only() -> None:
    cfg = WFMConfig(windows=8, mask_side=4)
    a = wfm_windows(cfg, np.array([3, 7]), 16, 16)
    b = wfm_windows(cfg, np.array([7]), 16, 16)
    assert torch.equal(a[1], b[0]) and not torch.equal(a[0], a[1])
    # Windows lie inside the image.
    assert (a[..., 0] + a[..., 2] <= 16).all() and (a[..., 1] + a[..., 3] <= 16).all()


def test_maps_do_not_depend_on_batching() -> None:
    loc = StaticFractionLocalizer()
    images = torch.cat([scene(), scene(changed=(9, 3, 5, 5))])
    cfg = WFMConfig(windows=16, mask_side=6, chunk_size=7)
    both = detect_wfm(loc, images, np.zeros(2, int), cfg, image_ids=np.array([10, 11]))
    second = detect_wfm(loc, images[1:], np.zeros(1, int), cfg, image_ids=np.array([11]))
    assert torch.equal(both.maps[1], second.maps[0])


def test_bad_config() -> None:
    with pytest.raises(ValueError, match="unknown mask mode"):
        WFMConfig(mode="blur")
    with pytest.raises(ValueError, match=">= 1"):
        WFMConfig(windows=0)
