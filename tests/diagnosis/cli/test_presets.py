"""``--preset`` of ``mapdiag detect`` / ``compare``: the preset's WFM, then the user's flags."""

from __future__ import annotations

import pytest

from diagnosis.change.detect import DetectConfig
from diagnosis.change.wfm import wfm_preset
from diagnosis.cli import _command_parser
from diagnosis.cli.detect import config_from_args

REQUIRED = {
    "detect": ["stacks", "--live", "L", "--checkpoint", "c", "--out", "o"],
    "compare": ["stacks", "--live", "L", "--classifier", "c", "--descriptor", "d", "--out", "o"],
}


@pytest.mark.parametrize("command", sorted(REQUIRED))
def test_default_preset_is_the_default_config(command: str) -> None:
    args = _command_parser(command).parse_args(REQUIRED[command])
    assert config_from_args(args) == DetectConfig()


@pytest.mark.parametrize("command", sorted(REQUIRED))
def test_paper_preset_is_seed_001_and_flags_override_it(command: str) -> None:
    parser = _command_parser(command)
    paper = config_from_args(parser.parse_args([*REQUIRED[command], "--preset", "paper"]))
    assert paper.wfm == wfm_preset("paper")
    assert (paper.wfm.mode, paper.wfm.evidence.kind, paper.wfm.fusion.rank_fusion) == (
        "erase",
        "failure",
        "sum",
    )
    wide = config_from_args(
        parser.parse_args([*REQUIRED[command], "--preset", "paper", "--wfm-mask-side", "100"])
    )
    assert wide.wfm == wfm_preset("paper", mask_side=100)
    assert wide.wfm.fusion == paper.wfm.fusion  # nested preset fields survive a flag


def test_unknown_preset_is_refused() -> None:
    with pytest.raises(SystemExit) as err:
        _command_parser("detect").parse_args([*REQUIRED["detect"], "--preset", "seed000"])
    assert err.value.code == 2
