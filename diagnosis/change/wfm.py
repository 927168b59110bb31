"""WFM change detection (seed 001): random weak-feature-map queries, fused per pixel.

For each live image with its coarse ground-truth place, ``N`` random square windows of side
``MS`` pixels make ``N`` masked queries ("synthetic maps with a narrower field of view",
``keep`` mode by default; seed 001's literal erasing is ``erase``). A query the localizer fails
says its evidence region is dominated by change; :mod:`diagnosis.change.fusion` turns the answers
into a per-pixel change map. Each image's windows are drawn from ``(seed, image id)`` alone, so
the maps do not depend on batching or on how ``torchrun`` ranks shard the images.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from diagnosis.change.fusion import FusionConfig
from diagnosis.evidence.engine import QueryResults
from diagnosis.evidence.registry import (
    EvidenceConfig,
    EvidenceInputs,
    gather_evidence,
    unread_settings,
)
from diagnosis.localizer.protocol import Localizer
from toolkit.core.config import FieldError, check_fields, param
from toolkit.core.errors import ConfigError
from toolkit.image.masks import MaskMode, check_mode, random_windows

#: Mask sides of seed 001's sweep, in pixels of a 256 px image (Fig. 3, Fig. 5).
PAPER_MASK_SIDES_256 = (50, 100, 120, 150, 200, 220, 250)


@dataclass(frozen=True)
class WFMConfig:
    windows: int = param(32, "random windows (queries) per live image", ">= 1")
    mask_side: int = param(
        50,
        "window side MS [px], at most the image side (seed 001: 100 at 256 px = 50 at 128 px); "
        "twin-features evidence: the windows whose values the region-level scores rank",
        ">= 1",
    )
    mode: str = param(
        "keep", "keep (zero outside the window: a narrower field of view) or erase (inside)"
    )
    seed: int = param(0, "seed of the windows (per image: seed and image id)", ">= 0")
    chunk_size: int = param(
        256, "queries per localizer call (the evidence kinds that query the localizer)", ">= 1"
    )
    fusion: FusionConfig = field(default_factory=FusionConfig)
    evidence: EvidenceConfig = field(default_factory=EvidenceConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.mode not in ("keep", "erase"):
            raise FieldError("WFMConfig", "mode", f"must be keep or erase (got {self.mode!r})")


#: evidence kinds that query the localizer with masked windows (twin-features makes no query)
QUERYING_KINDS = ("failure", "twin-failure", "twin-answers")


def unused_settings(config: WFMConfig) -> dict[str, str]:
    """The settings ``config``'s evidence kind does not read: dotted field path -> which
    evidence kinds read it (``mapdiag detect`` refuses such a flag when it is given)."""
    unused: dict[str, str] = {}
    if config.evidence.kind not in QUERYING_KINDS:
        unused["chunk_size"] = "evidence kinds " + ", ".join(QUERYING_KINDS)
    return unused | unread_settings(config.evidence)


def check_image_size(config: WFMConfig, height: int, width: int) -> None:
    """Refuse a window side larger than the images (it would be clipped to the image, every
    window the whole image and every map constant)."""
    if config.mask_side > min(height, width):
        raise ConfigError(
            f"--wfm-mask-side (mask_side) must be at most the image side, {min(height, width)} "
            f"px (got {config.mask_side} for {height} x {width} px images; seed 001's 100 px "
            f"at 256 px is {round(100 * min(height, width) / 256)} px here)"
        )


@dataclass
class ChangeMaps:
    """Change maps of a batch of live images and the queries behind them.

    Attributes:
        maps: float32 ``[B, H, W]`` (higher = change).
        queries: the ``B x M`` query results (windows, ranks, entropies, probabilities).
        values: float32 ``[B, M]`` each query's failure value (the region-level score).
        image_ids: int64 ``[B]`` which live images (stack indices) these are.
    """

    maps: torch.Tensor
    queries: QueryResults
    values: torch.Tensor
    image_ids: np.ndarray

    @staticmethod
    def concat(parts: list[ChangeMaps]) -> ChangeMaps:
        return ChangeMaps(
            torch.cat([p.maps for p in parts]),
            QueryResults.concat([p.queries for p in parts]),
            torch.cat([p.values for p in parts]),
            np.concatenate([p.image_ids for p in parts]),
        )


#: Named WFM settings. ``default``: what measured best (issue 10: the localizer's features of
#: the live image against the map twin's). ``paper``: seed 001's literal settings, to reproduce
#: it: erased windows of MS = 100 px at 256 px (50 at 128), ranks fused by ``1 / sum(1 / r)``,
#: the entropy bonus at 1 nat, the live failure as the evidence. ``full-visibility``: the
#: default with both opt-in sides of the seen-through evidence, the added side (the twins' own
#: sensors' free space, weight 1) and 4 nearby live scans' free space: cell mAP 1.09-1.16x the
#: default on held-out seeds 2 and 3 with both localizers, removed objects above DUFOMap's;
#: not the default, as every caller must then pass both free spaces (``detect`` casts them).
WFM_PRESETS: dict[str, dict[str, object]] = {
    "default": {},
    "full-visibility": {"evidence": {"seen_added": 1.0, "live_views": 4}},
    "paper": {
        "mode": "erase",
        "mask_side": 50,
        "fusion": {"evidence": "rank", "rank_fusion": "sum", "entropy_policy": "bonus"},
        "evidence": {"kind": "failure"},
    },
}


def wfm_preset(name: str = "default", **overrides: object) -> WFMConfig:
    """A named WFM setting (:data:`WFM_PRESETS`), fields overridden by ``overrides``."""
    from toolkit.core.config import from_dict, to_dict

    if name not in WFM_PRESETS:
        raise ValueError(f"unknown WFM preset {name!r}; choose from {sorted(WFM_PRESETS)}")
    merged = {**to_dict(WFMConfig()), **WFM_PRESETS[name]}
    for key, value in overrides.items():
        merged[key] = {**merged[key], **value} if isinstance(value, dict) else value  # type: ignore[dict-item]
    return from_dict(WFMConfig, merged)


def wfm_windows(config: WFMConfig, image_ids: np.ndarray, height: int, width: int) -> torch.Tensor:
    """int64 ``[B, N, 4]``: each image's windows from ``(config.seed, image id)``."""
    out = []
    for image_id in np.asarray(image_ids):
        gen = torch.Generator().manual_seed(int(config.seed) * 1_000_003 + int(image_id))
        out.append(random_windows(config.windows, height, width, config.mask_side, gen))
    return torch.stack(out) if out else torch.zeros(0, config.windows, 4, dtype=torch.int64)


def detect_wfm(
    localizer: Localizer,
    images: torch.Tensor,
    targets: np.ndarray | torch.Tensor,
    config: WFMConfig | None = None,
    image_ids: np.ndarray | None = None,
    *,
    twins: torch.Tensor | None = None,
    resolution_m: float = 1.0,
    twin_free: torch.Tensor | None = None,
    live_free: torch.Tensor | None = None,
) -> ChangeMaps:
    """WFM change maps for live images ``[B, C, H, W]`` with ground-truth places ``[B]``.

    ``twins``: the map twins ``[B, K, C, H, W]`` (:func:`diagnosis.evidence.twin.map_twins`), needed by the
    twin evidence kinds; ``resolution_m``: the images' pixel size (feature tolerance);
    ``twin_free``: the twins' own free space ``[B, K, H, W]`` (``Twins.free``), read by a
    ``seen_added`` weight above 0; ``live_free``: what the live sensors saw free ``[B, H, W]``
    (:func:`diagnosis.evidence.visibility.live_seen_free`), read by ``live_views`` above 0.
    """
    config = config or WFMConfig()
    b, _, h, w = images.shape
    check_image_size(config, h, w)
    ids = np.arange(b) if image_ids is None else np.asarray(image_ids)
    windows = wfm_windows(config, ids, h, w)
    mode: MaskMode = check_mode(config.mode)
    t = torch.as_tensor(np.asarray(targets.cpu() if isinstance(targets, torch.Tensor) else targets))
    inputs = EvidenceInputs(
        localizer, images, t, windows, mode, twins, resolution_m, config.chunk_size,
        twin_free=twin_free, live_free=live_free,
    )  # fmt: skip
    ev = gather_evidence(inputs, config.evidence, config.fusion)
    queries = ev.queries if ev.queries is not None else QueryResults.unasked(windows, mode)
    return ChangeMaps(ev.maps, queries, ev.values, ids)
