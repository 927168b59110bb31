"""The detection step: a localizer and a live session's image stack -> change maps on disk.

``detect(localizer, stack, config, out)`` is what ``mapdiag detect`` and the notebooks call.
Under ``torchrun`` the WFM detector shards the live images over the ranks (each image's
windows depend on its id only, so the maps equal a one-process run) and rank 0 gathers and
writes them. Relevance feedback (DSL) moves between images by design, so it runs on rank 0.

The output folder is a run folder (:mod:`toolkit.core.runfolder`) keyed by the configuration, the
live stack's content, the localizer's identity and the live images: a detection of the same
key is reused, another one is refused unless ``overwrite`` (which empties the folder, old
scores included), and readers (:meth:`Detection.load`, so ``mapdiag score``) refuse a folder
whose writer was interrupted. Live images other than the localizer's inputs (another
resolution, image size, place grid) are refused by name before anything is computed.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.distributed as torch_dist

from diagnosis.change.dsl import DSLConfig, run_dsl
from diagnosis.change.dufomap import DufomapConfig
from diagnosis.change.fusion import query_values
from diagnosis.change.wfm import ChangeMaps, WFMConfig, check_image_size, detect_wfm
from diagnosis.evidence.engine import localize
from diagnosis.evidence.registry import EvidenceConfig, reads_live_free, reads_twin_free
from diagnosis.evidence.twin import stack_twins
from diagnosis.evidence.visibility import live_seen_free
from diagnosis.localizer.protocol import Localizer
from toolkit.core.config import check_fields, param, to_dict
from toolkit.core.errors import ConfigError
from toolkit.core.io import read_json, read_npy, write_json, write_npy
from toolkit.core.runfolder import (
    MANIFEST,
    Overwrite,
    file_digest,
    fingerprint,
    open_run,
    read_manifest,
)
from toolkit.image.stacks import ImageStack
from toolkit.learn.inputs import RecordedModel, check_inputs, stack_inputs
from toolkit.learn.training import Dist

log = logging.getLogger(__name__)

DETECTION_KIND = "detection"


@dataclass(frozen=True)
class LiveConfig:
    every: int = param(8, "use every k-th live image that lies in a place class", ">= 1")
    max_images: int = param(0, "cap on the number of live images (0 = no cap)", ">= 0")
    batch_images: int = param(16, "live images per detector call", ">= 1")

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class DetectConfig:
    method: Literal["wfm", "dsl", "dufomap"] = param(
        "wfm",
        "wfm (seed 001), dsl (seed 000) or dufomap (the ray-casting peer: both sessions' raw "
        "scans and poses, no localizer; region windows from --wfm-*)",
    )
    live: LiveConfig = field(default_factory=LiveConfig)
    wfm: WFMConfig = field(default_factory=WFMConfig)
    dsl: DSLConfig = field(default_factory=DSLConfig)
    dufomap: DufomapConfig = field(default_factory=DufomapConfig)


def live_indices(stack: ImageStack, config: LiveConfig) -> np.ndarray:
    """Stack indices of the live images to diagnose: in a place class, every k-th."""
    idx = np.flatnonzero(stack.places >= 0)[:: config.every]
    return idx[: config.max_images] if config.max_images else idx


@dataclass
class Detection:
    """Change maps of live images and the queries that made them (numpy, CPU).

    Attributes:
        maps: float32 ``[B, H, W]`` (higher = change), in the live BEV image's pixels.
        image_ids: int64 ``[B]`` indices into the live stack.
        windows: int64 ``[B, M, 4]``; ranks, entropy, probs, values: ``[B, M]`` per query;
            active: bool ``[B, M]`` which queries were made (all, for WFM).
        mode: mask mode of the queries; meta: configuration and localizer accuracy.
    """

    maps: np.ndarray
    image_ids: np.ndarray
    windows: np.ndarray
    ranks: np.ndarray
    entropy: np.ndarray
    probs: np.ndarray
    values: np.ndarray
    active: np.ndarray
    mode: str
    meta: dict[str, Any]

    ARRAYS = ("maps", "image_ids", "windows", "ranks", "entropy", "probs", "values", "active")

    def save(
        self, out: str | Path, *, key: dict[str, Any] | None = None, overwrite: Overwrite = True
    ) -> Path:
        """Write the detection folder as a whole, replacing what it held (``overwrite=False``:
        refuse a detection of another ``key``; default key: the meta)."""
        out = Path(out)
        key = key if key is not None else {"meta": self.meta}
        with open_run(out, DETECTION_KIND, key, overwrite=overwrite) as run:
            run.begin()
            self.write(out)
            run.commit()
        return out

    def write(self, out: Path) -> None:
        """The folder's files (inside an open run, see :meth:`save`)."""
        for name in self.ARRAYS:
            write_npy(out / f"{name}.npy", getattr(self, name))
        write_json(out / "detection.json", {**self.meta, "mode": self.mode})

    def check_stack(self, stack: ImageStack) -> None:
        """Refuse to score this detection on a live stack other than the one it was made on
        (other stacks give other truths for the same image ids)."""
        made = self.meta.get("live_content")
        if made is not None and made != stack.content:
            raise ConfigError(
                f"{stack.path}: not the live stack this detection was made on "
                f"({self.meta.get('live_stack')}, other content); score it with those stacks"
            )

    @classmethod
    def load(cls, out: str | Path) -> Detection:
        """Reopen a detection folder; refuses an incomplete or mixed one by name."""
        out = Path(out)
        if not (out / MANIFEST).exists() and not (out / "detection.json").exists():
            raise ConfigError(f"{out}: no detection here (no {MANIFEST})")
        read_manifest(out, DETECTION_KIND, "run `mapdiag detect` again")
        meta = read_json(out / "detection.json")
        arrays = {name: read_npy(out / f"{name}.npy") for name in cls.ARRAYS}
        return cls(**arrays, mode=meta.pop("mode"), meta=meta)


def _from_maps(maps: ChangeMaps) -> dict[str, np.ndarray]:
    q = maps.queries
    return {
        "maps": maps.maps.numpy(),
        "image_ids": maps.image_ids,
        "windows": q.windows.numpy(),
        "ranks": q.ranks.numpy(),
        "entropy": q.entropy.numpy(),
        "probs": q.target_prob.numpy(),
        "values": maps.values.numpy(),
        "active": np.ones(q.ranks.shape, dtype=bool),
    }


def _gather(parts: dict[str, np.ndarray], dist: Dist) -> dict[str, np.ndarray]:
    if not dist.active:
        return parts
    everything: list[Any] = [None] * dist.world_size
    torch_dist.all_gather_object(everything, parts)
    merged = {k: np.concatenate([p[k] for p in everything]) for k in parts}
    order = np.argsort(merged["image_ids"], kind="stable")
    return {k: v[order] for k, v in merged.items()}


def detect(
    localizer: Localizer,
    stack: ImageStack,
    config: DetectConfig | None = None,
    out: str | Path | None = None,
    *,
    indices: np.ndarray | None = None,
    map_session: str = "",
    map_stack: ImageStack | None = None,
    dist: Dist | None = None,
    overwrite: Overwrite = False,
    progress: bool = True,
) -> Detection:
    """Change maps for a live session's images (see the module docstring).

    Args:
        localizer: either localizer, trained on the map session.
        stack: the live session's image stack (its places must be the localizer's).
        config: detector and live-image selection.
        out: folder to write the detection to (rank 0 only), or None.
        indices: live stack indices (default: :func:`live_indices`).
        map_session: the session the localizer represents (recorded for scoring).
        map_stack: that session's image stack, where evidence compares with the map twin
            (:mod:`diagnosis.evidence.registry`; the WFM default does).
        overwrite: replace a detection of another key in ``out`` (True: even one of the
            same key; "stale": keep one of the same key).
    """
    config = config or DetectConfig()
    if config.method == "dufomap":
        raise ConfigError(
            "--method dufomap asks no localizer: it reads both sessions' raw scans "
            "(diagnosis.change.dufomap_detect.detect_dufomap)"
        )
    if config.method == "wfm":
        check_image_size(config.wfm, *stack.shape[1:])
    dist = dist or Dist()
    ids = live_indices(stack, config.live) if indices is None else np.asarray(indices)
    if len(ids) == 0:
        raise ConfigError(f"{stack.path}: no live image lies in a place class")
    targets = stack.places[ids]
    if (targets < 0).any():
        raise ConfigError("every live image needs a ground-truth place (place id >= 0)")
    check_localizer_inputs(localizer, stack, targets)
    twins = _twin_source(config, map_stack)
    if out is None or not dist.is_main:
        return _detect(localizer, stack, config, ids, targets, map_session, twins, dist, progress)
    key = detection_key(localizer, stack, config, ids, map_session)
    if twins is not None:
        key["map"] = {"session": twins.session, "stack": twins.content}
    evidence = config.wfm.evidence if config.method == "wfm" else config.dsl.evidence
    if evidence.kind == "learned" and Path(evidence.model).is_file():
        key["change_net"] = file_digest(evidence.model)  # retrained in place: not the same
    reads = [stack.path] + ([map_stack.path] if map_stack is not None else [])
    with open_run(out, DETECTION_KIND, key, overwrite=overwrite, reads=reads) as run:
        if run.done and not dist.active:  # (the other ranks are computing their share)
            log.info("%s: up to date, skipped", out)
            return Detection.load(out)
        run.begin()
        detection = _detect(
            localizer, stack, config, ids, targets, map_session, twins, dist, progress
        )
        detection.write(Path(out))
        run.commit()
    return detection


def check_localizer_inputs(localizer: Localizer, stack: ImageStack, targets: np.ndarray) -> None:
    """Refuse live images the localizer was not made for, by name (:mod:`toolkit.learn.inputs`)."""
    if isinstance(localizer, RecordedModel):
        model = localizer.source.get("checkpoint") or type(localizer).__name__
        check_inputs(localizer.inputs, stack_inputs(stack), model, stack.path)
    unknown = sorted(set(targets.tolist()) - set(np.asarray(localizer.places).tolist()))
    if unknown:
        raise ConfigError(
            f"{stack.path}: place id(s) {unknown[:10]} unknown to the localizer (it knows "
            f"{len(localizer.places)} places): the stacks' place grid is not the localizer's"
        )


def detection_key(
    localizer: Localizer,
    stack: ImageStack,
    config: DetectConfig,
    ids: np.ndarray,
    map_session: str,
) -> dict[str, Any]:
    """What a detection is made from (module docstring)."""
    return {
        "config": to_dict(config),
        "live": {"session": stack.session, "stack": stack.content},
        "localizer": localizer_identity(localizer),
        "images": fingerprint(np.asarray(ids, dtype=np.int64).tolist()),
        "map_session": map_session,
    }


def localizer_identity(localizer: Localizer) -> dict[str, Any]:
    """What identifies a localizer in cache keys; one that cannot say (no ``source``) is
    identified by the object, so nothing cached by another process is taken for its."""
    source = localizer.source if isinstance(localizer, RecordedModel) else {}
    content = {k: v for k, v in source.items() if k != "checkpoint"}  # not where it lies
    return {"type": type(localizer).__name__, **(content or {"object": id(localizer)})}


def _twin_source(config: DetectConfig, map_stack: ImageStack | None) -> ImageStack | None:
    """The map stack twins come from, when the configured evidence compares with one."""
    evidence = config.wfm.evidence if config.method == "wfm" else config.dsl.evidence
    if not evidence.needs_twin:
        return None
    if map_stack is None or map_stack.bev is None:
        raise ConfigError(
            f"evidence {evidence.kind!r} compares live images with the map's own BEV images: "
            f"give the map session's stack (or --{config.method}-evidence-kind failure)"
        )
    return map_stack


def _twin_images(
    images: torch.Tensor,
    poses: np.ndarray,
    map_stack: ImageStack | None,
    count: int,
    free: bool = False,
) -> tuple[torch.Tensor | None, float, torch.Tensor | None]:
    """The ``count`` map twins ``[B, K, C, H, W]`` of live images at ``poses``, the images'
    pixel size [m] and, when ``free`` (:func:`~diagnosis.evidence.registry.reads_twin_free`), the twins' own free space."""
    if map_stack is None or map_stack.bev is None:
        return None, 1.0, None
    twins = stack_twins(images, poses, map_stack, count, free=free)
    return twins.views, map_stack.bev.resolution_m, twins.free


def _live_free(stack: ImageStack, ids: np.ndarray, evidence: EvidenceConfig) -> torch.Tensor | None:
    """What the live images ``ids`` and their session's nearby scans saw free, when the
    evidence reads it (:func:`~diagnosis.evidence.registry.reads_live_free`); else None."""
    if not reads_live_free(evidence) or stack.bev is None:
        return None
    return live_seen_free(stack, ids, evidence.live_views, evidence.seen_reach_m)


def _detect(
    localizer: Localizer,
    stack: ImageStack,
    config: DetectConfig,
    ids: np.ndarray,
    targets: np.ndarray,
    map_session: str,
    map_stack: ImageStack | None,
    dist: Dist,
    progress: bool,
) -> Detection:
    from tqdm.auto import tqdm

    images_all = torch.from_numpy(stack.float_images(ids))
    accuracy = localize(localizer, images_all, targets)

    if config.method == "wfm":
        mine = np.arange(len(ids))[dist.rank :: dist.world_size]
        step = config.live.batch_images
        parts = []
        for s in tqdm(range(0, len(mine), step), desc="wfm", disable=not progress):
            sel = mine[s : s + step]
            twins, res, free = _twin_images(
                images_all[sel], stack.poses[ids[sel]], map_stack, config.wfm.evidence.twins,
                reads_twin_free(config.wfm.evidence),
            )  # fmt: skip
            wfm = detect_wfm(
                localizer, images_all[sel], targets[sel], config.wfm, ids[sel],
                twins=twins, resolution_m=res, twin_free=free,
                live_free=_live_free(stack, ids[sel], config.wfm.evidence),
            )  # fmt: skip
            parts.append(wfm)
        local = (
            _from_maps(ChangeMaps.concat(parts))
            if parts
            else {k: np.zeros((0,)) for k in Detection.ARRAYS}
        )
        arrays = _gather(local, dist)
        mode = config.wfm.mode
    else:
        if dist.active and not dist.is_main:
            torch_dist.barrier()
            return Detection(**{k: np.zeros(0) for k in Detection.ARRAYS}, mode="keep", meta={})
        twins, res, free = _twin_images(
            images_all, stack.poses[ids], map_stack, config.dsl.evidence.twins,
            reads_twin_free(config.dsl.evidence),
        )  # fmt: skip
        result = run_dsl(
            localizer, images_all, targets, config.dsl, twins=twins, resolution_m=res,
            twin_free=free, live_free=_live_free(stack, ids, config.dsl.evidence),
        )  # fmt: skip
        q = result.queries
        arrays = {
            "maps": result.maps.numpy(),
            "image_ids": ids,
            "windows": q.windows.numpy(),
            "ranks": q.ranks.numpy(),
            "entropy": q.entropy.numpy(),
            "probs": q.target_prob.numpy(),
            "values": (
                query_values(q, config.dsl.fusion)[0]
                if result.values is None or config.dsl.evidence.kind == "failure"
                else result.values
            ).numpy(),
            "active": result.active.numpy(),
        }
        mode = "keep"
        accuracy["queries"] = float(result.n_queries)
        accuracy["localizer_calls"] = float(result.localizer_calls)
    meta = {
        "config": to_dict(config),
        "live_session": stack.session,
        "map_session": map_session,
        "live_stack": str(stack.path),
        "live_content": stack.content,
        "localizer": type(localizer).__name__,
        "localizer_accuracy": accuracy,
        "images": len(ids),
    }
    detection = Detection(**arrays, mode=mode, meta=meta)
    if dist.active and config.method == "dsl":
        torch_dist.barrier()
    log.info(
        "%s: %d live images, localizer top-1 %.3f (unmasked)",
        config.method,
        len(ids),
        accuracy["top1"],
    )
    return detection
