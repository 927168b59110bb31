"""``mapdiag index`` end to end on a synthetic stack and an untrained descriptor checkpoint."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from diagnosis.cli import main
from diagnosis.localizer.protocol import Localizer, entropy, place_columns, rank_of
from retrieval.descriptor import DescriptorConfig, build_descriptor
from retrieval.index import DescriptorIndex
from retrieval.localizer import RetrievalLocalizer
from tests.synthetic import place_pattern_stack, preprocess_folder
from toolkit.core.config import to_dict
from toolkit.image.bev import BEVConfig
from toolkit.image.places import PlaceConfig, PlaceTable
from toolkit.learn.checkpoint import save_checkpoint
from toolkit.learn.splits import SplitConfig


@pytest.fixture()
def stacks(tmp_path: Path) -> Path:
    """A `mapdiag preprocess`-shaped folder around a synthetic 4-place, 3-traversal stack."""
    out = tmp_path / "stacks"
    stack = place_pattern_stack(
        out / "map", n_places=4, per_place=6, traversals=3, session="map", bev=BEVConfig(size=32)
    )
    table = PlaceTable.build(stack.xy, PlaceConfig(min_images=1))
    return preprocess_folder(out, {"map": stack}, table, "map")


@pytest.fixture()
def checkpoint(tmp_path: Path) -> Path:
    """An untrained small G with the header fields load_descriptor and index_map read."""
    torch.manual_seed(0)
    arch = DescriptorConfig(width=8, dim=16, disc_width=8)
    model = build_descriptor(arch, 1)
    header = {
        "kind": "descriptor",
        "architecture": to_dict(arch),
        "input_shape": [1, 32, 32],
        "config": {"split": to_dict(SplitConfig(val_fraction=0.2)), "database_spacing_m": 2.5},
    }
    return save_checkpoint(
        tmp_path / "run" / "best.safetensors", {"model": model.state_dict()}, header
    )


def test_builds_saves_and_reloads_as_a_localizer(
    stacks: Path, checkpoint: Path, tmp_path: Path, capsys: Any
) -> None:
    out = tmp_path / "index"
    argv = ["index", str(stacks), "--checkpoint", str(checkpoint), "--out", str(out)]
    rc = main([*argv, "--kind", "flat", "--device", "cpu", "--k", "8", "--no-progress"])
    shown = capsys.readouterr().out
    assert rc == 0
    index = DescriptorIndex.load(out)
    assert f"{len(index)} x 16 descriptors, flat l1, spacing 2.5 m" in shown
    assert "validation images" in shown
    # Database = training traversals 0-1 (the checkpoint's split holds traversal 2 out).
    assert set(index.traversals.tolist()) <= {0, 1} and len(index) < 48
    head = index.header
    assert head["descriptor"]["checkpoint"] == str(checkpoint.resolve())
    assert head["k"] == 8 and head["temperature"] > 0
    assert head["calibration"]["mean_entropy_nat"] == pytest.approx(0.3, abs=1e-3)

    loc = RetrievalLocalizer.from_files(checkpoint, out, stacks / "places.csv", "cpu")
    assert loc.k == 8 and loc.temperature == pytest.approx(head["temperature"])
    images = torch.rand(3, 1, 32, 32)
    pdv = loc.predict(images)
    assert pdv.shape == (3, len(loc.places))
    np.testing.assert_allclose(pdv.sum(1).numpy(), 1.0, rtol=1e-5)
    assert loc.coarse_pose(images).shape == (3, 4, 4)
    # It meets the diagnosis protocol, so the detectors' rank/entropy readers apply.
    assert isinstance(loc, Localizer)
    ranks = rank_of(pdv, place_columns(loc.places, np.zeros(3, dtype=np.int64)))
    assert ((ranks >= 1) & (ranks <= len(loc.places))).all()
    assert (entropy(pdv) <= np.log(len(loc.places)) + 1e-5).all()


def test_missing_checkpoint_is_one_line(stacks: Path, tmp_path: Path, capsys: Any) -> None:
    argv = ["index", str(stacks), "--checkpoint", str(tmp_path / "none.safetensors")]
    rc = main([*argv, "--out", str(tmp_path / "index"), "--device", "cpu"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0 and "checkpoint not found" in err
