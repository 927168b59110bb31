"""The masked-query engine: many masked copies of live images through any localizer.

Queries are ``(image b, window m)`` pairs. They run in fixed-size chunks: per chunk the
windows' masks are built on the localizer's device by broadcasting (``[K, H, W]``), applied to
the gathered images, and the localizer answers all ``K`` at once; memory stays bounded
whatever the number of windows. Per query the engine returns the rank of the ground-truth
place (1 = best), the entropy of the PDV and the probability of the ground-truth place.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from diagnosis.localizer.protocol import Localizer, check_images, entropy, place_columns, rank_of
from toolkit.image.masks import MaskMode, check_mode, evidence_masks, window_masks


@dataclass
class QueryResults:
    """Answers to ``B x M`` masked queries (CPU tensors).

    Attributes:
        ranks: int64 ``[B, M]`` rank of the ground-truth place (1 = best).
        entropy: float32 ``[B, M]`` PDV entropy (nats).
        target_prob: float32 ``[B, M]`` probability of the ground-truth place.
        windows: int64 ``[B, M, 4]`` (top, left, height, width) in pixels.
        mode: the mask mode the queries used.
        pdv: float32 ``[B, M, P]`` the whole answers, when asked for (``keep_pdv``): evidence
            that compares two answers (:mod:`diagnosis.evidence.registry`) needs more than the target.
    """

    ranks: torch.Tensor
    entropy: torch.Tensor
    target_prob: torch.Tensor
    windows: torch.Tensor
    mode: MaskMode
    pdv: torch.Tensor | None = None

    def __len__(self) -> int:
        return int(self.ranks.shape[0])

    @staticmethod
    def unasked(windows: torch.Tensor, mode: MaskMode) -> QueryResults:
        """Windows no localizer was asked about (evidence that needs no query): rank 0,
        NaN entropy and probability, so nothing reads them as answers."""
        shape = windows.shape[:2]
        nan = torch.full(shape, float("nan"))
        return QueryResults(torch.zeros(shape, dtype=torch.int64), nan, nan.clone(), windows, mode)

    def select(self, index: slice | np.ndarray | torch.Tensor) -> QueryResults:
        return QueryResults(
            self.ranks[index],
            self.entropy[index],
            self.target_prob[index],
            self.windows[index],
            self.mode,
            None if self.pdv is None else self.pdv[index],
        )

    @staticmethod
    def concat(parts: list[QueryResults]) -> QueryResults:
        if not parts:
            raise ValueError("no query results to concatenate")
        return QueryResults(
            torch.cat([p.ranks for p in parts]),
            torch.cat([p.entropy for p in parts]),
            torch.cat([p.target_prob for p in parts]),
            torch.cat([p.windows for p in parts]),
            parts[0].mode,
            None if any(p.pdv is None for p in parts) else torch.cat([p.pdv for p in parts]),  # type: ignore[misc]
        )


def localizer_device(localizer: Localizer) -> torch.device:
    return torch.device(getattr(localizer, "device", "cpu"))


def run_queries(
    localizer: Localizer,
    images: torch.Tensor,
    targets: np.ndarray | torch.Tensor,
    windows: torch.Tensor,
    mode: MaskMode,
    *,
    chunk_size: int = 256,
    keep_pdv: bool = False,
) -> QueryResults:
    """Query ``localizer`` with every window of every image.

    Args:
        localizer: any object meeting :class:`diagnosis.localizer.protocol.Localizer`.
        images: float ``[B, C, H, W]`` live images in ``[0, 1]``.
        targets: ``[B]`` ground-truth place ids (from the localizer's place list).
        windows: int64 ``[M, 4]`` (the same windows for every image) or ``[B, M, 4]``.
        mode: ``keep`` (zero outside the window) or ``erase`` (zero inside).
        chunk_size: queries per localizer call (bounds memory).
        keep_pdv: also return every query's whole PDV.
    Returns:
        :class:`QueryResults` with ``[B, M]`` fields.
    """
    mode = check_mode(mode)
    check_images(images, localizer.input_shape)
    b, _, h, w = images.shape
    if windows.ndim == 2:
        windows = windows[None].expand(b, -1, -1)
    if windows.ndim != 3 or windows.shape[0] != b or windows.shape[2] != 4:
        raise ValueError(f"windows must be [M, 4] or [{b}, M, 4], got {list(windows.shape)}")
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    columns = place_columns(localizer.places, targets)
    m = windows.shape[1]
    device = localizer_device(localizer)
    flat_windows = windows.reshape(b * m, 4).to(torch.int64)
    image_of = torch.arange(b).repeat_interleave(m)
    ranks = torch.empty(b * m, dtype=torch.int64)
    ent = torch.empty(b * m, dtype=torch.float32)
    prob = torch.empty(b * m, dtype=torch.float32)
    pdvs = torch.empty(b * m, len(localizer.places), dtype=torch.float32) if keep_pdv else None
    images_dev = images.to(device, torch.float32)
    for start in range(0, b * m, chunk_size):
        sl = slice(start, min(start + chunk_size, b * m))
        idx = image_of[sl]
        keep = evidence_masks(window_masks(flat_windows[sl], h, w, device), mode)
        queries = images_dev[idx.to(device)] * keep[:, None].to(images_dev.dtype)
        pdv = localizer.predict(queries).float().cpu()
        cols = columns[idx]
        ranks[sl] = rank_of(pdv, cols)
        ent[sl] = entropy(pdv)
        prob[sl] = pdv.gather(1, cols[:, None])[:, 0]
        if pdvs is not None:
            pdvs[sl] = pdv
    return QueryResults(
        ranks.reshape(b, m),
        ent.reshape(b, m),
        prob.reshape(b, m),
        windows.clone(),
        mode,
        None if pdvs is None else pdvs.reshape(b, m, -1),
    )


def localize(
    localizer: Localizer, images: torch.Tensor, targets: np.ndarray | torch.Tensor, k: int = 5
) -> dict[str, float]:
    """Unmasked place accuracy: top-1 and top-``k`` of the ground-truth place."""
    check_images(images, localizer.input_shape)
    columns = place_columns(localizer.places, targets)
    pdv = localizer.predict(images).float().cpu()
    ranks = rank_of(pdv, columns)
    return {
        "top1": float((ranks == 1).float().mean()) if len(ranks) else float("nan"),
        f"top{k}": float((ranks <= k).float().mean()) if len(ranks) else float("nan"),
        "n": float(len(ranks)),
    }
