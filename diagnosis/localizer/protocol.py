"""The localizer protocol every detector diagnoses, and what is read from its answers.

A localizer answers an image batch with a probability density vector (PDV) over a fixed list
of places. From a PDV come the **rank** of the ground-truth place (1 = best) and the
**entropy** ``E = -sum p log p`` (seeds 000/001). Both the classifier and the retrieval
localizer meet this protocol structurally (no inheritance), so either can be handed to every
detector.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
import torch


@runtime_checkable
class Localizer(Protocol):
    """Anything with a place list and a batched ``predict``."""

    @property
    def places(self) -> np.ndarray:
        """int64 ``[P]`` place class ids, in the order of the PDV's columns."""

    @property
    def input_shape(self) -> tuple[int, int, int]:
        """``(C, H, W)`` of the images it takes."""

    def predict(self, images: torch.Tensor) -> torch.Tensor:
        """PDV float32 ``[B, P]`` (rows sum to 1) for images ``[B, C, H, W]`` in ``[0, 1]``."""


@runtime_checkable
class FeatureLocalizer(Localizer, Protocol):
    """A localizer that also shows its convolutional features (both of ours do).

    Change evidence can then compare what the localizer *sees* in a live image with what it
    sees in the map's image of the same place (:mod:`diagnosis.evidence.registry`, ``twin-features``).
    """

    def feature_maps(self, images: torch.Tensor) -> list[torch.Tensor]:
        """Feature maps ``[B, C_k, H_k, W_k]`` of images ``[B, C, H, W]``, finest first."""


def place_columns(places: np.ndarray, targets: np.ndarray | torch.Tensor) -> torch.Tensor:
    """PDV column of each target place id; a place the localizer does not know is an error."""
    places = np.asarray(places)
    t = np.asarray(targets.cpu() if isinstance(targets, torch.Tensor) else targets)
    order = np.argsort(places)
    pos = np.searchsorted(places[order], t).clip(0, len(places) - 1)
    found = places[order][pos] == t
    if not found.all():
        unknown = sorted(set(t[~found].tolist()))
        raise ValueError(
            f"place id(s) {unknown[:10]} unknown to the localizer (it knows {len(places)} places)"
        )
    return torch.as_tensor(order[pos], dtype=torch.int64)


def rank_of(probs: torch.Tensor, columns: torch.Tensor) -> torch.Tensor:
    """Rank (1 = best) of column ``columns[b]`` in each row of ``probs`` ``[B, P]``.

    Ties count against the target (rank = 1 + number of places with a *strictly* higher
    probability), so a flat PDV ranks every place first, and a retrieval PDV whose unmatched
    places share one value ranks them all alike.
    """
    columns = columns.to(probs.device)
    target = probs.gather(1, columns[:, None])
    return 1 + (probs > target).sum(dim=1)


def entropy(probs: torch.Tensor) -> torch.Tensor:
    """``-sum p log p`` (nats) per row of ``[B, P]``; ``0 log 0 = 0``."""
    return -(probs * torch.log(probs.clamp_min(1e-30))).sum(dim=1)


def check_images(images: torch.Tensor, shape: tuple[int, int, int]) -> None:
    """Raise a clear error when a batch does not match the localizer's input shape."""
    if images.ndim != 4 or tuple(images.shape[1:]) != tuple(shape):
        raise ValueError(
            f"expected images [B, {shape[0]}, {shape[1]}, {shape[2]}], got {list(images.shape)}"
        )
