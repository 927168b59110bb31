from __future__ import annotations

import numpy as np
import pytest
import torch

from diagnosis.change.fusion import FusionConfig
from diagnosis.change.wfm import WFMConfig, detect_wfm, unused_settings, wfm_windows
from diagnosis.evidence.registry import EvidenceConfig
from tests.diagnosis.fakes import StaticFractionLocalizer, scene

FAILURE = EvidenceConfig(kind="failure")


def test_change_map_is_high_on_the_changed_block() -> None:
    loc = StaticFractionLocalizer()
    image = scene(changed=(2, 2, 6, 6))
    cfg = WFMConfig(windows=64, mask_side=5, fusion=FusionConfig(evidence="rank"), evidence=FAILURE)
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
    cfg = WFMConfig(windows=16, mask_side=6, chunk_size=7, evidence=FAILURE)
    both = detect_wfm(loc, images, np.zeros(2, int), cfg, image_ids=np.array([10, 11]))
    second = detect_wfm(loc, images[1:], np.zeros(1, int), cfg, image_ids=np.array([11]))
    assert torch.equal(both.maps[1], second.maps[0])


def test_bad_config() -> None:
    with pytest.raises(ValueError, match=r"WFMConfig.mode must be keep or erase \(got 'blur'\)"):
        WFMConfig(mode="blur")
    with pytest.raises(ValueError, match=">= 1"):
        WFMConfig(windows=0)


@pytest.mark.parametrize("kind", ["twin-failure", "twin-answers", "twin-features"])
def test_twin_evidence_is_high_on_the_change_and_zero_elsewhere(kind: str) -> None:
    # The live image has a changed block the map twin lacks: every twin kind scores the block,
    # and a region that looks alike in both scores 0 however little it holds.
    loc = StaticFractionLocalizer()
    live = scene(changed=(2, 2, 6, 6))
    twin = scene(changed=(0, 0, 0, 0))
    ev = EvidenceConfig(kind=kind, tolerance_m=0, twins=1)
    cfg = WFMConfig(windows=64, mask_side=5, evidence=ev)
    out = detect_wfm(loc, live, np.array([0]), cfg, twins=twin)
    m = out.maps[0]
    assert m[3:7, 3:7].min() > 0
    assert float(m[12:, 12:].abs().max()) == 0.0
    on = (out.queries.windows[0, :, 0] < 8) & (out.queries.windows[0, :, 1] < 8)
    assert out.values[0, on].max() > 0
    if kind == "twin-features":  # no query is made: the windows are scored from features
        assert int(out.queries.ranks.abs().sum()) == 0 and loc.calls == 0


def test_twin_evidence_needs_the_twins() -> None:
    cfg = WFMConfig(windows=4, mask_side=5, evidence=EvidenceConfig(kind="twin-answers"))
    with pytest.raises(ValueError, match="map twin"):
        detect_wfm(StaticFractionLocalizer(), scene(), np.array([0]), cfg)
    with pytest.raises(ValueError, match="EvidenceConfig.kind must be one of failure, "):
        EvidenceConfig(kind="nope")


def test_detect_wfm_refuses_a_window_larger_than_its_images() -> None:
    import torch

    from diagnosis.change.wfm import WFMConfig, detect_wfm
    from toolkit.core.errors import ConfigError

    with pytest.raises(ConfigError, match="at most the image side, 16 px"):
        detect_wfm(None, torch.zeros(1, 1, 16, 16), np.zeros(1, int), WFMConfig(mask_side=17))  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kind", "read", "not_read"),
    [
        ("twin-features", {"evidence.twins", "evidence.region", "evidence.tolerance_m"},
         {"evidence.model"}),
        ("learned", {"evidence.twins", "evidence.region", "evidence.model"},
         {"evidence.tolerance_m", "evidence.level"}),
        ("failure", set(), {"evidence.twins", "evidence.region", "evidence.model"}),
    ],
)  # fmt: skip
def test_each_evidence_kind_reads_its_settings(kind: str, read: set, not_read: set) -> None:
    """Regression: ``--wfm-evidence-twins`` with the learned kind (which compares that many
    twins) was refused as unread, and ``--wfm-evidence-model`` with another kind ignored."""
    unused = unused_settings(WFMConfig(evidence=EvidenceConfig(kind=kind)))
    assert not read & set(unused) and not_read <= set(unused)
