"""What a model's input images must match: recorded in every model, checked by every consumer.

A classifier trained on 128 px images at 0.6 m takes 128 px images at 0.3 m without complaint,
and answers them wrongly (top-1 0.23 instead of 0.69 on the tiny world). So every model --
classifier and descriptor checkpoints, index folders -- records :func:`stack_inputs` of the
images it was made from: the representation, the image shape, the BEV parameters (size,
resolution, height band, height offset, gravity alignment) and, where its answers are
places, the place grid (cell size, origin, the place list). A consumer calls
:func:`check_inputs`, which refuses a mismatch naming the model, the field and both values.
The preset name is recorded for people only: two presets with the same parameters make the
same images.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from toolkit.core.errors import ConfigError
from toolkit.image.bev import bev_record
from toolkit.image.places import PlaceTable

#: Compared in this order; the first that differs is named.
FIELDS = (
    "representation",
    "shape",
    "bev.size",
    "bev.resolution_m",
    "bev.z_min_m",
    "bev.z_max_m",
    "bev.height_offset_m",
    "bev.terrain_cell_m",
    "gravity_align",
    "places.cell_m",
    "places.origin_x_m",
    "places.origin_y_m",
    "places.cells",
)


@runtime_checkable
class RecordedModel(Protocol):
    """A loaded model that knows what it was made from.

    Attributes:
        inputs: what its input images must match (:func:`stack_inputs` of its training data).
        source: what identifies the model itself (files and their content digests).
    """

    inputs: dict[str, Any]
    source: dict[str, Any]


def places_record(table: PlaceTable) -> dict[str, Any]:
    """The place grid and the place list (class ``k`` is ``cells[k]``)."""
    c = table.config
    return {
        "cell_m": c.cell_m,
        "origin_x_m": c.origin_x_m,
        "origin_y_m": c.origin_y_m,
        "cells": table.cells.tolist(),
    }


def stack_inputs(stack: Any, places: PlaceTable | None = None) -> dict[str, Any]:
    """What a model made from ``stack`` (an :class:`~toolkit.image.stacks.ImageStack`) must be fed.

    ``places`` defaults to the grid recorded in the stack (set by ``preprocess``).
    """
    params = stack.meta.get("params") or {}
    if stack.bev is not None:
        representation = "mnth-bev"
    elif "images" in params:
        representation = "camera"
    else:
        representation = "unknown"
    record: dict[str, Any] = {
        "representation": representation,
        "shape": list(stack.shape),
        "bev": bev_record(stack.bev) if stack.bev is not None else None,
        "gravity_align": params.get("gravity_align"),
        "preset": params.get("preset"),
    }
    grid = places_record(places) if places is not None else stack.meta.get("places")
    if grid is not None:
        record["places"] = grid
    return record


def header_inputs(header: Mapping[str, Any]) -> dict[str, Any]:
    """The inputs a checkpoint header records (older headers: input shape and places only)."""
    if "inputs" in header:
        return dict(header["inputs"])
    record: dict[str, Any] = {}
    if "input_shape" in header:
        record["shape"] = list(header["input_shape"])
    if "place_config" in header and "place_cells" in header:
        grid = header["place_config"]
        record["places"] = {
            "cell_m": grid["cell_m"],
            "origin_x_m": grid["origin_x_m"],
            "origin_y_m": grid["origin_y_m"],
            "cells": header["place_cells"],
        }
    return record


def _get(record: Mapping[str, Any], field: str) -> Any:
    value: Any = record
    for part in field.split("."):
        if not isinstance(value, Mapping) or part not in value:
            return None
        value = value[part]
    return value


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return float(a) == float(b)
    return bool(a == b)


def check_inputs(
    recorded: Mapping[str, Any],
    actual: Mapping[str, Any],
    model: str | Path,
    data: str | Path,
) -> None:
    """Refuse images ``actual`` that a model recording ``recorded`` was not made for.

    A field either side leaves unrecorded (an older model, a hand-made stack) is not compared.

    Raises:
        ConfigError: ``"<model>: made for <field> <value>, but <data> has <value>"``.
    """
    for field in FIELDS:
        want, have = _get(recorded, field), _get(actual, field)
        if want is None or have is None or _same(want, have):
            continue
        advice = "preprocess with the model's settings or use a model made for these images"
        if field == "places.cells":
            raise ConfigError(
                f"{model}: made for a place list (places.cells) of {len(want)} places, but "
                f"{data} has {'another of ' if len(want) == len(have) else ''}{len(have)}; "
                f"{advice}"
            )
        preset = recorded.get("preset")
        made = f" (preset {preset})" if preset and field.startswith("bev.") else ""
        raise ConfigError(
            f"{model}: made for {field} {want!r}{made}, but {data} has {have!r}; {advice}"
        )
