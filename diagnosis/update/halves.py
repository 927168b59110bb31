"""The evaluation protocol of map maintenance: the new season split by traversal.

A new season driven at least twice gives an *update half* (the first traversals: what the
robot re-surveys, what selection may look at and what an update may train on) and an
*evaluation half* (the last ``eval_traversals`` traversals: only ever localized, after the
update, to measure it). Splitting by traversal, not by time inside one drive, keeps the
halves apart: consecutive scans are ~2 m apart, so a split by time would put near-duplicates
of every evaluation image into the update half. Only images inside a place class count.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.core.errors import ConfigError, DatasetError
from toolkit.image.stacks import ImageStack


@dataclass(frozen=True)
class Halves:
    """Stack indices of the two halves of a new session (sorted, disjoint).

    Attributes:
        update: int64 ``[U]`` images of the update traversals (in a place class).
        evaluate: int64 ``[E]`` images of the evaluation traversals (in a place class).
        update_traversals, eval_traversals: the traversal ids of each half.
    """

    update: np.ndarray
    evaluate: np.ndarray
    update_traversals: tuple[int, ...]
    eval_traversals: tuple[int, ...]

    def check_unseen(self, indices: np.ndarray, what: str) -> None:
        """Raise when ``indices`` touch the evaluation half or leave the update half."""
        indices = np.asarray(indices, dtype=np.int64)
        leaked = np.intersect1d(indices, self.evaluate)
        if len(leaked):
            raise ValueError(
                f"{what} uses {len(leaked)} evaluation-half image(s), e.g. {leaked[:5]}"
            )
        outside = np.setdiff1d(indices, self.update)
        if len(outside):
            raise ValueError(f"{what} uses {len(outside)} image(s) outside the update half")


def split_halves(stack: ImageStack, eval_traversals: int = 1) -> Halves:
    """Update / evaluation halves of ``stack`` by traversal (module docstring).

    Raises:
        DatasetError: the session was driven fewer than ``eval_traversals + 1`` times.
    """
    if eval_traversals < 1:
        raise ConfigError(f"eval_traversals must be >= 1, got {eval_traversals}")
    ids = np.unique(stack.traversals)
    if len(ids) <= eval_traversals:
        raise DatasetError(
            f"{stack.path}: session {stack.session} was driven {len(ids)} time(s); map "
            f"maintenance needs at least {eval_traversals + 1} traversals (an update half and "
            f"an evaluation half that is never trained on), e.g. `mapdiag simulate OUT "
            f"--query-traversals 2`"
        )
    held = ids[len(ids) - eval_traversals :]
    in_place = stack.places >= 0
    is_eval = np.isin(stack.traversals, held)
    update = np.flatnonzero(~is_eval & in_place)
    evaluate = np.flatnonzero(is_eval & in_place)
    if len(update) == 0 or len(evaluate) == 0:
        raise DatasetError(
            f"{stack.path}: a half of session {stack.session} has no image in a place"
        )
    return Halves(
        update,
        evaluate,
        tuple(int(t) for t in ids[: len(ids) - eval_traversals]),
        tuple(int(t) for t in held),
    )
