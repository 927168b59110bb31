"""Small synthetic image stacks for unit tests (no simulator, no LiDAR): each place has its own
random pattern of blobs, each image is that pattern slightly shifted with noise, so a model
that learns anything beats chance quickly."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolkit.core.config import to_dict
from toolkit.core.geometry import planar_pose
from toolkit.core.io import write_json, write_npy
from toolkit.core.runfolder import open_run
from toolkit.image.bev import BEVConfig
from toolkit.image.places import PlaceTable
from toolkit.image.stacks import STACK_KIND, STACK_VERSION, ImageStack, stack_key, write_table


def write_stack(
    out: Path,
    images: np.ndarray,
    poses: np.ndarray,
    traversals: np.ndarray,
    places: np.ndarray,
    session: str = "synthetic",
    bev: BEVConfig | None = None,
) -> ImageStack:
    """Write an :class:`ImageStack` folder from arrays (uint8 images ``[N, C, H, W]``);
    ``bev`` makes it pass for a BEV stack made with those parameters."""
    n = len(images)
    stamps = np.arange(n, dtype=np.int64) * 1_000_000 + traversals.astype(np.int64) * 10**9
    params = {"bev": to_dict(bev)} if bev is not None else {}
    source = {"session": session, "format": "synthetic"}
    with open_run(out, STACK_KIND, stack_key(params), inputs=source, overwrite=True) as run:
        run.begin()
        write_npy(out / "images.npy", images.astype(np.uint8))
        write_npy(out / "poses.npy", poses)
        write_table(out / "table.csv", poses, stamps, traversals, np.arange(n), places)
        write_json(
            out / "meta.json",
            {
                "version": STACK_VERSION,
                "params": params,
                "bev": to_dict(bev) if bev is not None else None,
                "source": source,
                "count": n,
                "skipped": [],
            },
        )
        run.commit()
    return ImageStack(out)


def preprocess_folder(
    out: Path, stacks: dict[str, ImageStack], places: PlaceTable, map_session: str
) -> Path:
    """Commit ``out`` (holding ``stacks``) as a `mapdiag preprocess` output, readable with
    :func:`toolkit.image.preprocess.open_stacks`."""
    import shutil

    from toolkit.image.preprocess import PREPROCESS_KIND, commit_stacks

    # The stacks were written first; a run folder only takes what its writer puts there, so
    # they move in once it is open (as `preprocess` writes them inside its open run).
    staging = out.with_name(out.name + ".staging")
    out.rename(staging)
    with open_run(out, PREPROCESS_KIND, {"format": "synthetic"}) as run:
        run.begin()
        for name, stack in stacks.items():
            shutil.move(str(staging / Path(stack.path).name), str(out / name))
        staging.rmdir()
        moved = {name: ImageStack(out / name) for name in stacks}
        info = {"data": None, "format": "synthetic", "bev": None}
        commit_stacks(run, moved, places, map_session, info)
    return out


def place_pattern_stack(
    out: Path,
    *,
    n_places: int = 4,
    per_place: int = 12,
    traversals: int = 3,
    shape: tuple[int, int, int] = (1, 32, 32),
    seed: int = 0,
    noise: float = 0.1,
    session: str = "synthetic",
    bev: BEVConfig | None = None,
) -> ImageStack:
    """Places on a line 40 m apart; ``per_place`` images per place and traversal."""
    rng = np.random.default_rng(seed)
    c, h, w = shape
    # BEV-like: each place is a few random "walls" (thin bright rectangles) on an empty image.
    patterns = np.zeros((n_places, c, h, w), dtype=np.float32)
    for p in range(n_places):
        for _ in range(6):
            r0, c0 = rng.integers(0, h - 4), rng.integers(0, w - 4)
            if rng.random() < 0.5:
                rh, rw = 2, rng.integers(w // 4, w // 2)
            else:
                rh, rw = rng.integers(h // 4, h // 2), 2
            patterns[p, :, r0 : r0 + rh, c0 : c0 + rw] = rng.uniform(0.5, 1.0)
    images, poses, trav, places = [], [], [], []
    for t in range(traversals):
        for p in range(n_places):
            for k in range(per_place):
                shift = rng.integers(-1, 2, size=2)
                img = np.roll(patterns[p], tuple(shift), axis=(1, 2))
                speckle = (rng.random(img.shape) < noise * 0.3) * rng.random(img.shape)
                img = np.clip(np.maximum(img, speckle), 0, 1)
                images.append(np.rint(img * 255).astype(np.uint8))
                x = 40.0 * p + 20.0 + (k - per_place / 2) * 2.0
                poses.append(planar_pose(x, 20.0 + 0.5 * t, 0.0))
                trav.append(t)
                places.append(p)
    return write_stack(
        out, np.stack(images), np.stack(poses), np.array(trav), np.array(places), session, bev
    )


def synthetic_stacks(
    out: Path,
    *,
    n_places: int = 4,
    per_place: int = 12,
    traversals: int = 3,
    shape: tuple[int, int, int] = (1, 32, 32),
    seed: int = 0,
) -> Path:
    """A preprocess-style folder: a map session (several traversals), a query session, the
    place table and config.json, readable with :func:`toolkit.image.preprocess.open_stacks`."""
    from toolkit.image.places import PlaceConfig

    map_stack = place_pattern_stack(
        out / "map",
        n_places=n_places,
        per_place=per_place,
        traversals=traversals,
        shape=shape,
        seed=seed,
        session="map",
    )
    query = place_pattern_stack(
        out / "query",
        n_places=n_places,
        per_place=per_place,
        traversals=1,
        shape=shape,
        seed=seed,
        noise=0.2,
        session="query",
    )
    table = PlaceTable.build(map_stack.xy, PlaceConfig(min_images=1))
    return preprocess_folder(out, {"map": map_stack, "query": query}, table, "map")
