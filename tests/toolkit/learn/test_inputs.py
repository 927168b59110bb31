"""What a model's inputs must match (toolkit.learn.inputs): known answers on hand-made records."""

from __future__ import annotations

import re

import numpy as np
import pytest

from toolkit.core.config import to_dict
from toolkit.core.errors import ConfigError
from toolkit.image.places import PlaceConfig, PlaceTable
from toolkit.learn.inputs import check_inputs, header_inputs, places_record

BEV = {"size": 128, "resolution_m": 0.6, "z_min_m": 0.5, "z_max_m": 1.5, "height_offset_m": 0.5}
TABLE = PlaceTable(PlaceConfig(), np.array([[0, 0], [1, 0]]), np.array([30, 25]))
RECORD = {
    "representation": "mnth-bev",
    "shape": [1, 128, 128],
    "bev": BEV,
    "gravity_align": True,
    "preset": "cpu",
    "places": places_record(TABLE),
}


def with_(path: str, value: object) -> dict:
    """RECORD with the dotted field ``path`` set to ``value``."""
    out = {**RECORD, "bev": dict(BEV), "places": dict(RECORD["places"])}  # type: ignore[arg-type]
    head, _, tail = path.partition(".")
    if tail:
        out[head][tail] = value  # type: ignore[index]
    else:
        out[head] = value
    return out


def test_the_same_record_passes_and_ints_equal_floats() -> None:
    check_inputs(RECORD, RECORD, "m.safetensors", "stacks/live")
    check_inputs(RECORD, with_("bev.height_offset_m", 0.5), "m", "d")
    check_inputs(with_("bev.size", 128.0), RECORD, "m", "d")


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("bev.resolution_m", 0.3, "m: made for bev.resolution_m 0.6 (preset cpu), but d has 0.3"),
        ("shape", [1, 64, 64], "m: made for shape [1, 128, 128], but d has [1, 64, 64]"),
        ("bev.z_max_m", 2.0, "m: made for bev.z_max_m 1.5 (preset cpu), but d has 2.0"),
        ("gravity_align", False, "m: made for gravity_align True, but d has False"),
        ("places.cell_m", 20.0, "m: made for places.cell_m 40.0, but d has 20.0"),
        (
            "places.cells",
            [[0, 0]],
            "m: made for a place list (places.cells) of 2 places, but d has 1",
        ),
        ("places.cells", [[0, 0], [2, 0]], "of 2 places, but d has another of 2"),
        ("representation", "camera", "m: made for representation 'mnth-bev', but d has 'camera'"),
    ],
)
def test_a_mismatch_names_model_field_and_both_values(
    field: str, value: object, message: str
) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)):
        check_inputs(RECORD, with_(field, value), "m", "d")


def test_unrecorded_fields_are_not_compared() -> None:
    """An older model records the shape (and places) only; a hand-made stack has no grid."""
    old = {"shape": [1, 128, 128]}
    check_inputs(old, with_("bev.resolution_m", 0.3), "m", "d")
    check_inputs(RECORD, {"shape": [1, 128, 128]}, "m", "d")
    with pytest.raises(ConfigError, match="shape"):
        check_inputs(old, with_("shape", [1, 64, 64]), "m", "d")


def test_older_checkpoint_headers_give_shape_and_places() -> None:
    header = {"input_shape": [1, 128, 128], **TABLE.to_header()}
    assert header_inputs(header) == {"shape": [1, 128, 128], "places": places_record(TABLE)}
    assert header_inputs({"inputs": RECORD, "input_shape": [9]}) == RECORD
    assert places_record(TABLE)["cell_m"] == to_dict(PlaceConfig())["cell_m"] == 40.0
