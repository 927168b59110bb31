"""The retrieval localizer: a learned descriptor + the faiss database, answering over places.

It meets the diagnosis's localizer protocol structurally (``places``, ``input_shape``,
``predict``), so every detector runs on it as on the place classifier (DESIGN, "Localizers").

From the top-``K`` database neighbours of a query (distances ``d_1 <= ... <= d_K``):

* place score ``s_p`` = the smallest distance among the neighbours labelled ``p``;
* a place with no neighbour gets ``s_p = d_K + margin * tau`` (so every such place shares
  one, the lowest, probability: ``e^-margin`` times what a place at the K-th distance gets);
* PDV ``= softmax(-s / tau)`` over the ``P`` places.

Neighbours outside every place class (label -1) still give the coarse pose but no place score.

**Temperature.** ``tau`` is in the metric's unit (L1 distances between unit 256-d descriptors
are O(1..20), and depend on the training), so no fixed value fits every descriptor. It is
calibrated on the validation split of the map session (never the test traversal): the value
at which unmasked validation queries have a mean PDV entropy of ``target_entropy_nat``
(default 0.3 nat). The diagnosis counts ``E > 1.0`` nat as failure evidence (seed 001), so an
unchanged, unmasked query must sit well below 1 nat, yet not at 0, where the PDV would be
one-hot and ``-log p`` (the continuous evidence) would carry no gradation. The entropy is
monotone in ``tau`` (it rises from the ties at the minimum to its large-tau limit), so
bisection finds it. ``mapdiag index`` (:mod:`retrieval.index_map`) calibrates it and stores
it in the index header.
"""

from __future__ import annotations

import logging
import math
import secrets
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from retrieval.index import INDEX_KIND, DescriptorIndex
from toolkit.core.errors import ConfigError, DatasetError
from toolkit.core.runfolder import content_id, file_digest
from toolkit.image.places import PlaceTable
from toolkit.learn.inputs import check_inputs, places_record
from toolkit.learn.runtime import INFERENCE_BATCH

log = logging.getLogger(__name__)

#: images ``[B, C, H, W]`` float in ``[0, 1]`` -> descriptors ``[B, dim]`` (e.g. ``G.embed``).
Embed = Callable[[torch.Tensor], torch.Tensor]


def place_scores(
    distances: np.ndarray | torch.Tensor,
    columns: np.ndarray | torch.Tensor,
    n_places: int,
    temperature: float,
    margin: float,
) -> torch.Tensor:
    """Per-place distance ``s`` float64 ``[B, P]`` from ``K`` neighbours (module docstring).

    Args:
        distances: ``[B, K]`` ascending neighbour distances (``inf`` = no neighbour).
        columns: int ``[B, K]`` PDV column (place id) of each neighbour, ``-1`` = none.
        temperature, margin: ``tau`` (metric units) and the absent places' margin (in tau).
    """
    d = torch.as_tensor(distances, dtype=torch.float64)
    c = torch.as_tensor(columns, dtype=torch.int64)
    if d.ndim != 2 or d.shape != c.shape:
        raise ValueError(f"distances {list(d.shape)} and columns {list(c.shape)} must be [B, K]")
    if c.numel() and int(c.max()) >= n_places:
        raise ValueError(f"place column {int(c.max())} outside the {n_places} places")
    finite = torch.isfinite(d)
    d_k = torch.where(finite, d, torch.zeros_like(d)).amax(dim=1)  # K-th (largest) distance
    fill = d_k + margin * temperature
    scores = fill[:, None].expand(len(d), n_places).clone()
    use = finite & (c >= 0)
    src = torch.where(use, d, fill[:, None].expand_as(d))
    return scores.scatter_reduce_(1, torch.where(use, c, 0), src, reduce="amin")


def pdv_from_neighbours(
    distances: np.ndarray | torch.Tensor,
    columns: np.ndarray | torch.Tensor,
    n_places: int,
    temperature: float,
    margin: float = 1.0,
) -> torch.Tensor:
    """PDV float32 ``[B, P]`` = ``softmax(-place_scores / tau)`` (see :func:`place_scores`)."""
    if not temperature > 0:
        raise ValueError(f"temperature must be positive, got {temperature}")
    scores = place_scores(distances, columns, n_places, temperature, margin)
    return torch.softmax(-scores / temperature, dim=1).float()


def mean_entropy(pdv: torch.Tensor) -> float:
    """Mean over rows of ``-sum p log p`` (nats) of a PDV ``[B, P]``."""
    p = pdv.double()
    return float(-(p * torch.log(p.clamp_min(1e-300))).sum(dim=1).mean())


def calibrate_temperature(
    distances: np.ndarray,
    columns: np.ndarray,
    n_places: int,
    *,
    target_entropy_nat: float = 0.3,
    margin: float = 1.0,
) -> float:
    """``tau`` at which the mean PDV entropy of these queries is ``target_entropy_nat``.

    Args:
        distances, columns: ``[Q, K]`` neighbours of unmasked validation queries.
    Returns:
        tau in the metric's unit. If even tau -> 0 leaves the mean entropy above the target
        (ties at the best distance), the smallest tried tau is returned with a warning; a
        target the PDV cannot reach at any tau raises :class:`ConfigError`.
    """
    d = np.asarray(distances, dtype=np.float64)
    gaps = (d[:, -1:] - d)[np.isfinite(d)]
    scale = float(np.median(gaps[gaps > 0])) if (gaps > 0).any() else 1.0
    # Only the absent places' scores move with tau (d_K + margin * tau): split them off once,
    # so each bisection step is a few numpy operations on [Q, P].
    base = place_scores(d, columns, n_places, 0.0, 0.0).numpy()
    absent = place_scores(d, columns, n_places, 1.0, 1.0).numpy() != base

    def entropy_at(log_tau: float) -> float:
        tau = math.exp(log_tau)
        logits = -(base + absent * (margin * tau)) / tau
        logits -= logits.max(axis=1, keepdims=True)
        p = np.exp(logits)
        p /= p.sum(axis=1, keepdims=True)
        return float(-(p * np.log(np.maximum(p, 1e-300))).sum(axis=1).mean())

    lo, hi = math.log(scale * 1e-6), math.log(scale * 1e6)
    top = entropy_at(hi)
    if target_entropy_nat >= top:
        raise ConfigError(
            f"a mean PDV entropy of {target_entropy_nat} nat is out of reach (at most "
            f"{top:.3f} nat with {n_places} places and margin {margin}); lower the target"
        )
    if entropy_at(lo) >= target_entropy_nat:
        log.warning("temperature calibration: entropy stays above the target (tied neighbours)")
        return math.exp(lo)
    for _ in range(60):  # bisection in log tau; 60 halvings of a 27.6 range: ~1e-17 relative
        mid = 0.5 * (lo + hi)
        if entropy_at(mid) < target_entropy_nat:
            lo = mid
        else:
            hi = mid
    return math.exp(0.5 * (lo + hi))


class RetrievalLocalizer:
    """Descriptor + database as a localizer over the place classes.

    Args:
        embed: images ``[B, C, H, W]`` in ``[0, 1]`` -> descriptors ``[B, dim]``.
        index: the database (its ``places`` are the items' place ids).
        place_table: the place classes; PDV column ``k`` is class ``k``, as for the classifier.
        input_shape: ``(C, H, W)`` the descriptor takes.
        k: neighbours retrieved per query (``K``).
        temperature: ``tau`` (metric units; see :func:`calibrate_temperature`).
        margin: absent places score ``d_K + margin * tau``.
        batch_size: images per ``embed`` call.
        inputs: what its images must match (:mod:`toolkit.learn.inputs`; default: what the
            index recorded, else the shape and the place grid).
        source: what identifies it (default: nothing that survives the process).
        features: images -> the descriptor's feature maps, finest first (its stem and taps),
            for evidence that compares features (:meth:`feature_maps`); None if not known.
    """

    def __init__(
        self,
        embed: Embed,
        index: DescriptorIndex,
        place_table: PlaceTable,
        input_shape: tuple[int, int, int],
        *,
        k: int = 25,
        temperature: float = 1.0,
        margin: float = 1.0,
        batch_size: int = INFERENCE_BATCH,
        inputs: dict[str, Any] | None = None,
        source: dict[str, Any] | None = None,
        features: Callable[[torch.Tensor], list[torch.Tensor]] | None = None,
    ) -> None:
        if k < 1 or batch_size < 1:
            raise ConfigError(f"k and batch_size must be >= 1, got k={k}, batch={batch_size}")
        if not temperature > 0 or margin < 0:
            raise ConfigError(f"need temperature > 0 and margin >= 0 ({temperature}, {margin})")
        if len(index) and int(index.places.max()) >= len(place_table):
            raise DatasetError(
                f"the index holds place id {int(index.places.max())}, the place table only "
                f"{len(place_table)} places: it was built with another place table"
            )
        self.embed = embed
        self.index = index
        self.place_table = place_table
        self._input_shape = (int(input_shape[0]), int(input_shape[1]), int(input_shape[2]))
        self.k = k
        self.temperature = float(temperature)
        self.margin = float(margin)
        self.batch_size = batch_size
        default = {"shape": list(self._input_shape), "places": places_record(place_table)}
        self.inputs: dict[str, Any] = inputs or index.header.get("inputs") or default
        self.source: dict[str, Any] = source or {"in_memory": secrets.token_hex(8)}
        self.features = features

    @property
    def places(self) -> np.ndarray:
        """int64 ``[P]`` class ids ``0 .. P-1``."""
        return self.place_table.ids

    @property
    def input_shape(self) -> tuple[int, int, int]:
        return self._input_shape

    def descriptors(self, images: torch.Tensor) -> np.ndarray:
        """float32 ``[B, dim]`` descriptors of images ``[B, C, H, W]`` in ``[0, 1]``."""
        c, h, w = self._input_shape
        if images.ndim != 4 or tuple(images.shape[1:]) != self._input_shape:
            raise ValueError(f"expected images [B, {c}, {h}, {w}], got {list(images.shape)}")
        with torch.no_grad():
            out = [
                self.embed(images[s : s + self.batch_size]).detach().float().cpu()
                for s in range(0, len(images), self.batch_size)
            ]
        z = torch.cat(out).numpy() if out else np.zeros((0, self.index.dim), np.float32)
        if z.shape != (len(images), self.index.dim):
            raise ValueError(
                f"embed returned {list(z.shape)} for {len(images)} images; the index holds "
                f"dim {self.index.dim}"
            )
        return z

    def neighbours(
        self, images: torch.Tensor, k: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Top-``k`` (default ``K``) database items: ``(distances [B, k], indices [B, k])``."""
        if len(images) == 0:
            kk = min(k or self.k, len(self.index))
            return np.zeros((0, kk), np.float32), np.zeros((0, kk), np.int64)
        return self.index.search(self.descriptors(images), k or self.k)

    def columns(self, indices: np.ndarray) -> np.ndarray:
        """PDV column (place id) ``[B, K]`` of database items ``indices``; -1 stays -1."""
        return np.where(indices >= 0, self.index.places[indices.clip(0)], -1)

    def pdv_of_neighbours(self, distances: np.ndarray, indices: np.ndarray) -> torch.Tensor:
        """PDV ``[B, P]`` from database neighbours (indices ``-1`` = none)."""
        return pdv_from_neighbours(
            distances, self.columns(indices), len(self.place_table), self.temperature, self.margin
        )

    def predict(self, images: torch.Tensor) -> torch.Tensor:
        """PDV float32 ``[B, P]`` (CPU; rows sum to 1) for images ``[B, C, H, W]`` in ``[0, 1]``."""
        return self.pdv_of_neighbours(*self.neighbours(images))

    def feature_maps(self, images: torch.Tensor) -> list[torch.Tensor]:
        """The descriptor's feature maps ``[B, C_k, H_k, W_k]``, finest first (CPU)."""
        if self.features is None:
            raise ConfigError("this retrieval localizer was built without its feature maps")
        c, h, w = self._input_shape
        if images.ndim != 4 or tuple(images.shape[1:]) != self._input_shape:
            raise ValueError(f"expected images [B, {c}, {h}, {w}], got {list(images.shape)}")
        parts = [
            self.features(images[s : s + self.batch_size])
            for s in range(0, len(images), self.batch_size)
        ]
        return [torch.cat([p[k] for p in parts]).float().cpu() for k in range(len(parts[0]))]

    def coarse_pose(self, images: torch.Tensor) -> np.ndarray:
        """float64 ``[B, 4, 4]``: the top-1 neighbour's T_world_sensor (seed 002's coarse pose).

        NaN where IVF found no neighbour at all.
        """
        _, idx = self.neighbours(images, 1)
        poses = self.index.poses[idx[:, 0].clip(0)].copy()
        poses[idx[:, 0] < 0] = np.nan
        return poses

    def calibrate(self, images: torch.Tensor, target_entropy_nat: float = 0.3) -> float:
        """Set ``temperature`` so unmasked ``images`` have mean entropy ``target_entropy_nat``."""
        d, idx = self.neighbours(images)
        self.temperature = calibrate_temperature(
            d,
            self.columns(idx),
            len(self.place_table),
            target_entropy_nat=target_entropy_nat,
            margin=self.margin,
        )
        return self.temperature

    @classmethod
    def from_files(
        cls,
        checkpoint: str | Path,
        index_dir: str | Path,
        places_csv: str | Path,
        device: str | torch.device = "auto",
        *,
        k: int | None = None,
        temperature: float | None = None,
        margin: float | None = None,
        batch_size: int = INFERENCE_BATCH,
    ) -> RetrievalLocalizer:
        """Rebuild from a descriptor checkpoint, a ``mapdiag index`` folder and ``places.csv``.

        ``k``, ``temperature`` and ``margin`` default to what the index header recorded.
        An index built with another descriptor, or over another place list than
        ``places_csv``, is refused by name.
        """
        from retrieval.embed import as_device, load_descriptor

        dev = as_device(device)
        model = load_descriptor(checkpoint, dev)
        index = DescriptorIndex.load(index_dir)
        head = index.header
        digest = file_digest(checkpoint)
        built = head.get("descriptor", {}).get("sha256")
        if built is not None and built != digest:
            raise ConfigError(
                f"{index_dir}: built with the descriptor {head['descriptor'].get('checkpoint')}"
                f", not {checkpoint} (another file); rebuild it with `mapdiag index`"
            )
        table = PlaceTable.load(places_csv)
        check_inputs(
            head.get("inputs", {}), {"places": places_record(table)}, index_dir, places_csv
        )
        tau = temperature if temperature is not None else head.get("temperature")
        if tau is None:
            raise DatasetError(
                f"{index_dir}: the index records no calibrated temperature; pass temperature="
            )
        shape = head.get("input_shape") or model.input_shape
        if shape is None:
            raise DatasetError(f"{index_dir}: neither index nor checkpoint records an input shape")

        def embed(x: torch.Tensor) -> torch.Tensor:
            return model.embed(x.to(dev, torch.float32))

        @torch.no_grad()
        def features(x: torch.Tensor) -> list[torch.Tensor]:
            return model.feature_maps(x.to(dev, torch.float32))

        return cls(
            embed,
            index,
            table,
            (int(shape[0]), int(shape[1]), int(shape[2])),
            k=k or int(head.get("k", 25)),
            temperature=float(tau),
            margin=float(margin if margin is not None else head.get("margin", 1.0)),
            batch_size=batch_size,
            source={
                "checkpoint": str(Path(checkpoint).resolve()),
                "sha256": digest,
                "index": content_id(index_dir, INDEX_KIND),
            },
            features=features,
        )
