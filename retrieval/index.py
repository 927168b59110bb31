"""The descriptor database: a faiss index plus what each database item is (pose, place, source).

Seed 002 answers a query with the database descriptor at the smallest L1 distance and takes
its pose as the coarse pose, so the default index is exact ``IndexFlat`` with
``METRIC_L1``. Large databases switch to ``IndexIVFFlat`` (faiss supports ``METRIC_L1`` on
IVF: the coarse quantizer is an L1 ``IndexFlat``, the lists are scanned with L1; only the
k-means that places the list centroids is L2, which costs recall, not correctness).

``search`` always returns *distances* (smaller = closer) in the metric's own unit, whatever
faiss returns natively: L1 = ``sum |a - b|``; L2 = Euclidean ``||a - b||`` (faiss returns the
square); ``ip`` = ``1 - a.b`` (cosine distance for L2-normalised descriptors; faiss returns the
similarity). So a temperature or a margin means the same thing under every metric.

On disk (one folder, written by :meth:`DescriptorIndex.save`)::

    index.faiss      faiss.write_index (never pickled)
    poses.npy        float64 [N, 4, 4] T_world_sensor of each database item
    places.npy       int64 [N] place class id (-1: outside every class)
    sessions.npy     int64 [N] position in header["sessions"] of the item's source session
    image_index.npy  int64 [N] index of the item in its session's image stack
    stamps.npy       int64 [N] microseconds;  traversals.npy  int64 [N]
    header.json      version, the index config, kind/metric actually used, dim, count, session
                     names, and whatever the builder recorded about the descriptor (checkpoint
                     path, its config, input shape, temperature)
    manifest.json    written last (a run folder, :mod:`toolkit.core.runfolder`): the key and every
                     file's size and digest; an index without a complete one is refused
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from toolkit.core.config import check_fields, from_dict, param, to_dict
from toolkit.core.errors import ConfigError, DatasetError
from toolkit.core.io import atomic_path, read_json, read_npy, write_json, write_npy
from toolkit.core.runfolder import Overwrite, open_run, read_manifest

log = logging.getLogger(__name__)


def import_faiss() -> Any:
    """faiss, with its loader quiet: importing it logs an INFO line and a ModuleNotFoundError
    for every CPU-specific build it tries before the one that loads (noise, not a fault)."""
    logging.getLogger("faiss.loader").setLevel(logging.WARNING)
    import faiss

    return faiss


INDEX_VERSION = 1
INDEX_KIND = "descriptor index"
Metric = Literal["l1", "l2", "ip"]
Kind = Literal["flat", "ivf", "auto"]
_ARRAYS = ("poses", "places", "sessions", "image_index", "stamps", "traversals")


@dataclass(frozen=True)
class IndexConfig:
    metric: Literal["l1", "l2", "ip"] = param(
        "l1", "distance: l1 (seed 002), l2 (Euclidean) or ip (1 - dot)"
    )
    kind: Literal["flat", "ivf", "auto"] = param(
        "auto", "flat (exact), ivf (inverted lists), auto (ivf above ivf_min_size)"
    )
    ivf_min_size: int = param(50_000, "auto picks IVF from this many database items on", ">= 1")
    nlist: int | None = param(
        None, "IVF lists (default: 4 sqrt(N), at least 39 items per list)", ">= 1"
    )
    nprobe: int = param(
        16, "IVF lists scanned per query (benchmarks/bench_faiss.py tunes it)", ">= 1"
    )
    seed: int = param(0, "seed of the IVF k-means", ">= 0")

    def __post_init__(self) -> None:
        check_fields(self)
        if self.nprobe < 1:
            raise ConfigError(f"IndexConfig.nprobe must be >= 1, got {self.nprobe}")
        if self.nlist is not None and self.nlist < 1:
            raise ConfigError(f"IndexConfig.nlist must be >= 1, got {self.nlist}")
        if self.ivf_min_size < 1:
            raise ConfigError(f"IndexConfig.ivf_min_size must be >= 1, got {self.ivf_min_size}")


def resolve_kind(config: IndexConfig, n: int) -> Literal["flat", "ivf"]:
    """The index kind ``config`` asks for on ``n`` items ("auto" -> IVF from ``ivf_min_size``)."""
    if config.kind == "auto":
        return "ivf" if n >= config.ivf_min_size else "flat"
    return config.kind


def default_nlist(n: int) -> int:
    """``4 sqrt(N)`` lists (the usual faiss rule), capped so each list trains on >= 39 items.

    faiss warns below 39 training points per centroid: k-means then places centroids poorly.
    """
    return max(1, min(int(4 * math.sqrt(n)), n // 39))


def _faiss_metric(faiss: Any, metric: Metric) -> int:
    return {"l1": faiss.METRIC_L1, "l2": faiss.METRIC_L2, "ip": faiss.METRIC_INNER_PRODUCT}[metric]


def _as_vectors(x: np.ndarray, name: str, dim: int | None = None) -> np.ndarray:
    x = np.asarray(x)
    if x.ndim != 2 or x.shape[0] == 0 or x.shape[1] == 0:
        raise ValueError(f"{name} must be a non-empty [N, dim] array, got shape {x.shape}")
    if dim is not None and x.shape[1] != dim:
        raise ValueError(f"{name} have dim {x.shape[1]}, the index holds dim {dim}")
    x = np.ascontiguousarray(x, dtype=np.float32)
    if not np.isfinite(x).all():
        raise ValueError(f"{name} contain NaN or infinite values")
    return x


def _make_faiss(vectors: np.ndarray, config: IndexConfig, kind: str) -> Any:
    faiss = import_faiss()

    n, dim = vectors.shape
    metric = _faiss_metric(faiss, config.metric)
    index: Any
    if kind == "flat":
        index = faiss.IndexFlat(dim, metric)
    else:
        nlist = config.nlist or default_nlist(n)
        if nlist > n:
            raise ConfigError(f"IVF with nlist={nlist} needs at least {nlist} items, got {n}")
        quantizer = faiss.IndexFlat(dim, metric)
        index = faiss.IndexIVFFlat(quantizer, dim, nlist, metric)
        index.cp.seed = config.seed
        index.train(vectors)
        index.nprobe = min(config.nprobe, nlist)
    index.add(vectors)
    return index


class DescriptorIndex:
    """A faiss index over ``N`` database descriptors and the items they describe.

    Attributes:
        index: the faiss index (``IndexFlat`` or ``IndexIVFFlat``).
        config: the :class:`IndexConfig` it was built with; ``kind`` the kind actually used.
        poses: float64 ``[N, 4, 4]`` T_world_sensor; ``places``, ``sessions``,
            ``image_index``, ``stamps`` (us), ``traversals``: int64 ``[N]``.
        session_names: names indexed by ``sessions``.
        header: what the builder recorded (descriptor checkpoint, input shape, temperature).
    """

    def __init__(
        self,
        index: Any,
        config: IndexConfig,
        *,
        poses: np.ndarray,
        places: np.ndarray,
        sessions: np.ndarray,
        image_index: np.ndarray,
        stamps: np.ndarray,
        traversals: np.ndarray,
        session_names: Sequence[str],
        header: dict[str, Any] | None = None,
    ) -> None:
        n = int(index.ntotal)
        self.index = index
        self.config = config
        self.poses = np.asarray(poses, dtype=np.float64)
        if self.poses.shape != (n, 4, 4):
            raise ValueError(f"poses must be [{n}, 4, 4], got {self.poses.shape}")
        self.places = _column(places, n, "places")
        self.sessions = _column(sessions, n, "sessions")
        self.image_index = _column(image_index, n, "image_index")
        self.stamps = _column(stamps, n, "stamps")
        self.traversals = _column(traversals, n, "traversals")
        self.session_names = tuple(session_names)
        if n and not 0 <= self.sessions.min() <= self.sessions.max() < len(self.session_names):
            raise ValueError(f"session ids out of range of {len(self.session_names)} name(s)")
        self.header: dict[str, Any] = dict(header or {})

    def __len__(self) -> int:
        return int(self.index.ntotal)

    def __repr__(self) -> str:
        return f"DescriptorIndex({len(self)} x {self.dim}, {self.kind}, {self.config.metric})"

    @property
    def dim(self) -> int:
        return int(self.index.d)

    @property
    def kind(self) -> Literal["flat", "ivf"]:
        return "ivf" if hasattr(self.index, "nprobe") else "flat"

    @property
    def xy(self) -> np.ndarray:
        """World XY ``[N, 2]`` (metres) of the database items."""
        return self.poses[:, :2, 3]

    @property
    def item_sessions(self) -> np.ndarray:
        """str ``[N]``: the source session name of each item."""
        return np.asarray(self.session_names, dtype=str)[self.sessions]

    def vectors(self) -> np.ndarray:
        """float32 ``[N, dim]``: the database descriptors read back from faiss, in item order.

        Why: a map update grows or thins the database; :func:`build_index` on the changed
        set rebuilds it without re-embedding the old items.
        """
        if self.kind == "ivf":
            self.index.make_direct_map()
        return np.asarray(self.index.reconstruct_n(0, len(self)), dtype=np.float32)

    def search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` nearest database items of each query.

        Args:
            queries: float ``[Q, dim]``.
            k: neighbours per query; more than ``len(self)`` is clamped to ``len(self)``.
        Returns:
            ``(distances float32 [Q, k], indices int64 [Q, k])``, best first, distances in the
            metric's unit (module docstring). IVF may find fewer than ``k`` items in the
            probed lists: the missing slots hold index ``-1`` and distance ``+inf``.
        """
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        queries = _as_vectors(queries, "queries", self.dim)
        k = min(k, len(self))
        raw, idx = self.index.search(queries, k)
        missing = idx < 0
        metric = self.config.metric
        if metric == "l2":
            dist = np.sqrt(np.maximum(raw, 0.0))
        elif metric == "ip":
            dist = 1.0 - raw
        else:
            dist = raw
        dist = np.where(missing, np.inf, dist).astype(np.float32)
        return dist, idx.astype(np.int64)

    def save(
        self,
        folder: str | Path,
        *,
        key: dict[str, Any] | None = None,
        overwrite: Overwrite = True,
    ) -> Path:
        """Write the index folder as a whole (module docstring), replacing what it held.

        ``key`` (default: the header) identifies the index; with ``overwrite=False`` a
        folder holding an index of another key is refused.
        """
        folder = Path(folder)
        key = key if key is not None else self.file_header()
        with open_run(folder, INDEX_KIND, key, overwrite=overwrite) as run:
            run.begin()
            self.write(folder)
            run.commit()
        return folder

    def file_header(self) -> dict[str, Any]:
        """What ``header.json`` holds: the builder's header plus the fixed fields."""
        return {
            **self.header,
            "version": INDEX_VERSION,
            "config": to_dict(self.config),
            "kind": self.kind,
            "metric": self.config.metric,
            "dim": self.dim,
            "count": len(self),
            "session_names": list(self.session_names),
        }

    def write(self, folder: str | Path) -> None:
        """Write the files of the index folder (inside an open run, see :meth:`save`)."""
        faiss = import_faiss()

        folder = Path(folder)
        with atomic_path(folder / "index.faiss", suffix=".faiss") as tmp:
            faiss.write_index(self.index, str(tmp))
        for name in _ARRAYS:
            write_npy(folder / f"{name}.npy", getattr(self, name))
        write_json(folder / "header.json", self.file_header())

    @classmethod
    def load(cls, folder: str | Path, nprobe: int | None = None) -> DescriptorIndex:
        """Reopen a folder written by :meth:`save` (``nprobe`` overrides the saved one)."""
        folder = Path(folder)
        read_manifest(folder, INDEX_KIND, "build it with `mapdiag index`")
        header = read_json(folder / "header.json")
        if header.get("version") != INDEX_VERSION:
            raise DatasetError(
                f"{folder}: index version {header.get('version')} != {INDEX_VERSION}; rebuild it"
            )
        config = from_dict(IndexConfig, header["config"])
        index = read_faiss(folder / "index.faiss")
        if hasattr(index, "nprobe"):
            index.nprobe = min(nprobe or config.nprobe, int(index.nlist))
        arrays = {name: read_npy(folder / f"{name}.npy") for name in _ARRAYS}
        fixed = {"version", "config", "kind", "metric", "dim", "count", "session_names"}
        return cls(
            index,
            config,
            **arrays,
            session_names=header["session_names"],
            header={k: v for k, v in header.items() if k not in fixed},
        )


def read_faiss(path: str | Path) -> Any:
    """A faiss index file; :class:`DatasetError` naming it when it is missing, truncated or
    corrupt (faiss raises a RuntimeError quoting its C++ source)."""
    faiss = import_faiss()
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: faiss index file not found")
    try:
        return faiss.read_index(str(path))
    except RuntimeError as exc:
        size = path.stat().st_size
        found = re.search(r"read error in .*?: (\d+) != (\d+)", str(exc))
        why = (
            f"truncated faiss index ({size} bytes; a read of {found.group(2)} bytes got "
            f"{found.group(1)})"
            if found
            else "truncated or corrupt faiss index"
        )
        raise DatasetError(f"{path}: {why}; build the index again with `mapdiag index`") from exc


def _column(values: np.ndarray, n: int, name: str) -> np.ndarray:
    values = np.asarray(values)
    if values.shape != (n,):
        raise ValueError(f"{name} must have shape [{n}], got {values.shape}")
    return values.astype(np.int64)


def build_index(
    descriptors: np.ndarray,
    poses: np.ndarray,
    places: np.ndarray,
    config: IndexConfig | None = None,
    *,
    session: str | Sequence[str] = "database",
    image_index: np.ndarray | None = None,
    stamps: np.ndarray | None = None,
    traversals: np.ndarray | None = None,
    header: dict[str, Any] | None = None,
) -> DescriptorIndex:
    """Index ``N`` database descriptors with the items they describe.

    Args:
        descriptors: float ``[N, dim]``.
        poses: float64 ``[N, 4, 4]`` T_world_sensor; places: int ``[N]`` (-1 = no class).
        config: metric and kind (default: exact L1).
        session: the source session of every item, or one name per item.
        image_index: index of each item in its session's stack (default ``0..N-1``).
        stamps: microseconds (default 0); traversals: default 0.
        header: recorded in ``header.json`` (descriptor checkpoint, input shape, ...).
    """
    config = config or IndexConfig()
    vectors = _as_vectors(descriptors, "descriptors")
    n = len(vectors)
    names = [session] * n if isinstance(session, str) else list(session)
    if len(names) != n:
        raise ValueError(f"{len(names)} session names for {n} descriptors")
    session_names, session_ids = np.unique(np.asarray(names, dtype=str), return_inverse=True)
    zeros = np.zeros(n, dtype=np.int64)
    kind = resolve_kind(config, n)
    index = _make_faiss(vectors, config, kind)
    log.info("indexed %d x %d descriptors (%s, %s)", n, vectors.shape[1], kind, config.metric)
    return DescriptorIndex(
        index,
        config,
        poses=poses,
        places=places,
        sessions=session_ids.reshape(-1),
        image_index=np.arange(n) if image_index is None else image_index,
        stamps=zeros if stamps is None else stamps,
        traversals=zeros if traversals is None else traversals,
        session_names=[str(s) for s in session_names],
        header=header,
    )
