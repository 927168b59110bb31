from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from diagnosis.change.fusion import FusionConfig
from diagnosis.evidence.bev_paste import paste_object
from diagnosis.evidence.learned import change_net
from diagnosis.evidence.registry import EvidenceConfig, EvidenceInputs, gather_evidence
from diagnosis.evidence.visibility import seen_free
from toolkit.core.errors import ConfigError
from toolkit.image.preprocess import open_stacks


def _inputs(images: torch.Tensor, twins: torch.Tensor, free: bool = False) -> EvidenceInputs:
    b, _, h, w = images.shape
    windows = torch.tensor([[0, 0, h, w], [0, 0, h // 2, w // 2]]).expand(b, 2, 4).clone()
    x = EvidenceInputs(object(), images, torch.zeros(b), windows, "keep", twins, 0.6)  # type: ignore[arg-type]
    if free:  # the twins here stand where the live sensor does: their free space is their own
        views = twins[:, None] if twins.ndim == 4 else twins
        x.twin_free = torch.stack([seen_free(views[:, k], 0.6) for k in range(views.shape[1])], 1)
    return x


@pytest.fixture(scope="module")
def map_images(tiny_stacks: Path) -> torch.Tensor:
    stacks = open_stacks(tiny_stacks)
    stack = stacks.stacks[stacks.map_session]
    return torch.from_numpy(stack.float_images(np.arange(0, 40, 10)))


def test_same_views_show_no_change(tiny_change_net: Path, map_images: torch.Tensor) -> None:
    cfg = EvidenceConfig(kind="learned", model=str(tiny_change_net), twins=2)
    twins = map_images[:, None].expand(-1, 2, -1, -1, -1).clone()
    ev = gather_evidence(_inputs(map_images, twins), cfg, FusionConfig())
    assert ev.maps.shape == (len(map_images), *map_images.shape[-2:])
    assert ev.values.shape == (len(map_images), 2) and ev.queries is None
    assert torch.allclose(ev.maps, torch.zeros_like(ev.maps), atol=1e-5)


@pytest.mark.parametrize("net", ["tiny_change_net", "tiny_joint_net"])
def test_a_pasted_object_stands_out(
    net: str, map_images: torch.Tensor, request: pytest.FixtureRequest
) -> None:
    # A 3 x 3 block of points pasted 10 px ahead of the sensor into the live image only: the
    # learned map is higher on it than on the image's unchanged occupied pixels on average,
    # through a features network and through a joint one.
    model = request.getfixturevalue(net)
    twins = map_images[:, None].clone()
    live = map_images.clone()
    h, w = live.shape[-2:]
    r0, c0 = h // 2 - 12, w // 2 - 1
    masks = []
    for k in range(len(live)):
        img, mask, _ = paste_object(live[k].numpy(), np.full((1, 3, 3), 0.6, np.float32), (r0, c0))
        live[k] = torch.from_numpy(img)
        masks.append(mask)
    cfg = EvidenceConfig(kind="learned", model=str(model), twins=1, seen_through=0.0)
    maps = gather_evidence(_inputs(live, twins, free=True), cfg, FusionConfig()).maps
    on = torch.from_numpy(np.stack(masks))
    static = (twins[:, 0].amax(1) > 0) & (live.amax(1) > 0) & ~on
    assert maps[on].mean() > maps[static].mean()


def test_a_joint_network_reads_all_views_at_once(
    tiny_joint_net: Path, map_images: torch.Tensor
) -> None:
    # views > 1: one answer for the set, so the order of the views does not matter, and its
    # change probabilities lie in [0, 1]
    twins = torch.stack([map_images, map_images.roll(1, 0), map_images.roll(2, 0)], 1)
    cfg = EvidenceConfig(kind="learned", model=str(tiny_joint_net), twins=3, seen_through=0.0)
    maps = gather_evidence(_inputs(map_images, twins, free=True), cfg, FusionConfig()).maps
    flipped = _inputs(map_images, twins.flip(1), free=True)
    assert torch.allclose(maps, gather_evidence(flipped, cfg, FusionConfig()).maps, atol=1e-6)
    assert maps.min() >= 0 and maps.max() <= 1


def test_a_joint_network_needs_the_twins_free_space(
    tiny_joint_net: Path, map_images: torch.Tensor
) -> None:
    cfg = EvidenceConfig(kind="learned", model=str(tiny_joint_net), twins=1)
    with pytest.raises(ValueError, match="own free space"):
        gather_evidence(_inputs(map_images, map_images[:, None]), cfg, FusionConfig())


def test_missing_model_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="needs the change network"):
        change_net("")
    with pytest.raises(ConfigError, match="no change network weights file"):
        change_net(tmp_path / "nothing.safetensors")


def test_learned_compares_with_the_map() -> None:
    assert EvidenceConfig(kind="learned").needs_twin
