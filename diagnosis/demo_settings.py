"""The demo's configuration: :class:`DemoConfig` (every setting, a flag of ``mapdiag demo``),
its presets (:data:`DEMO_PRESETS`: the full small-world run and the ``quick`` tiny one) and
:func:`demo_config`. The pipeline that runs it is :mod:`diagnosis.demo`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from diagnosis.change.fusion import FusionConfig
from toolkit.core.config import check_fields, from_dict, param, to_dict
from toolkit.core.errors import ConfigError
from toolkit.image.preprocess import PreprocessConfig

NCLT_PAIRS = ("2012-01-22:2012-03-31", "2012-03-31:2012-08-04", "2012-08-04:2012-11-17")


@dataclass(frozen=True)
class DemoConfig:
    size: str = param("small", "synthetic world size: tiny, small, small-hard, full")
    seed: int = param(0, "seed of the world and of every model", ">= 0")
    data: str = param(
        "", "an existing dataset root to run on: a simulated world, or an NCLT-layout folder"
    )
    device: Literal["auto", "cpu", "cuda"] = param("auto", "auto, cpu or cuda")
    terrain_cell_m: float = param(
        0.0, "heights above each scan's own terrain on cells of this side [m] (sloped real "
        "ground, --data; 0: above one level under the sensor)", ">= 0",
    )  # fmt: skip
    pairs: tuple[str, ...] = param(NCLT_PAIRS, "season pairs MAP:LIVE (seed 001's WI-SP, ...)")
    classifier_epochs: int = param(6, "classifier training epochs (map season)", ">= 1")
    descriptor_epochs: int = param(5, "descriptor training epochs (map season)", ">= 1")
    descriptor_preset: str = param(
        "recipe", "descriptor training preset (retrieval.train_config.PRESETS; cpu: until issue 17)"
    )
    localization_z_max_m: float = param(
        # issue 17: in the 0.5-1.5 m band every learned descriptor trails Scan Context (max
        # height, no ceiling) by 6-12 points; with the walls and trunks up to 6 m a polar one
        # beats it on every season and at every turn (README, "Localization")
        6.0, "the localization descriptor's own stacks keep heights up to this [m] (0: no "
        "such descriptor; the diagnosed localizers stay in the change band)", ">= 0",
    )  # fmt: skip
    localization_preset: str = param(
        "polar", "the localization descriptor's training preset (retrieval.train_config.PRESETS)"
    )
    localization_epochs: int = param(
        # its validation R@1 reaches 1.0 at epoch 3 on seeds 0 and 2 (the rate halves after 4)
        3,
        "the localization descriptor's training epochs (map season)",
        ">= 1",
    )
    finetune_epochs: int = param(2, "classifier epochs on another map season (map update)", ">= 1")
    train_every: int = param(2, "train on every k-th map image (neighbours 2 m apart)", ">= 1")
    live_every: int = param(12, "diagnose every k-th live image in a place class", ">= 1")
    sweep_every: int = param(24, "MS sweep and strategies: every k-th live image", ">= 1")
    localize_every: int = param(4, "localization tables: every k-th query image", ">= 1")
    windows: int = param(32, "WFM windows per live image", ">= 1")
    mask_side: int = param(50, "WFM window side MS [px] (seed 001's 100 at 256 px)", ">= 1")
    ms_sweep: tuple[int, ...] = param(
        (25, 50, 75, 100), "MS sweep [px] (seed 001's 50..200 at 256 px)", ">= 1"
    )
    th_sweep: tuple[float, ...] = param((4.0, 8.0, 20.0, 40.0, 60.0), "TH sweep [%]", "[0, 100]")
    query_fractions: tuple[float, ...] = param(
        (0.05, 0.1, 0.2), "relevance feedback: DSL query fractions swept", "(0, 1]",
        was=("budgets",),
    )  # fmt: skip
    data_truth: bool = param(
        True, "also make registration-based ground truth (on the --detail-pairs)"
    )
    multimap: bool = param(True, "run multi-map mutual diagnosis (one classifier per season)")
    maintenance: bool = param(
        True, "map maintenance: update each map with a budget of the next season (driven "
        "twice; on the --detail-pairs)",
    )  # fmt: skip
    survey_fractions: tuple[float, ...] = param(
        (0.05, 0.1, 0.2, 0.4), "map maintenance: survey fractions (of the update half)", "(0, 1]",
        was=("maintenance_budgets",),
    )  # fmt: skip
    maintenance_draws: int = param(2, "map maintenance: random draws per survey fraction", ">= 1")
    realism_every: int = param(40, "realism table: every k-th scan of each session", ">= 1")
    detail_pairs: int = param(
        # the demo's 10-minute budget (seed 0, per pair on this machine, 2 vCPU): the paper
        # preset ~19 s, the sweeps ~20 s, the registration truth ~10 s, map maintenance ~28 s
        # (benchmarks/bench_change_detection.py runs the paper preset on every pair)
        1, "the studies beside the diagnosis run on the first N pairs (0: every pair): the "
        "seeds' own settings (paper preset), the MS / TH / strategy sweeps, the registration "
        "truth and map maintenance; the diagnosis on the main truth, the learned evidence and "
        "the peer run on every pair", ">= 0",
    )  # fmt: skip
    study_sides: tuple[int, ...] = param(
        (25, 50, 75, 100), "study: mask sides [px] whose localizability is measured", ">= 1"
    )
    change_net_steps: int = param(
        # seed 0 WI->SP: 50 steps scored as 150 (cell mAP 0.627 both) at a third of the time
        50, "learned evidence: change network steps on the map season (0, or a map season "
        "driven once: no learned rows)", ">= 0",
    )  # fmt: skip
    change_net: str = param(
        # seed 0, 50 steps, cell mAP WI->SP / SP->SU / SU->AU: features 0.661 / 0.664 / 0.592,
        # joint 0.683 / 0.686 / 0.609 (with the seen-through evidence both)
        "joint", "learned evidence: the change network's preset "
        "(diagnosis.evidence.learn_change.CHANGE_NET_PRESETS; its steps are change_net_steps)",
    )  # fmt: skip
    fusion: FusionConfig = field(default_factory=FusionConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        from diagnosis.evidence.learn_change import CHANGE_NET_PRESETS

        if self.change_net not in CHANGE_NET_PRESETS:
            raise ConfigError(
                f"change_net {self.change_net!r} is not one of {sorted(CHANGE_NET_PRESETS)}"
            )
        from toolkit.sim.config import SIM_PRESETS

        if self.size not in SIM_PRESETS:
            raise ConfigError(f"size {self.size!r} is not a world preset {sorted(SIM_PRESETS)}")
        counts = ("classifier_epochs", "descriptor_epochs", "finetune_epochs", "train_every",
                  "live_every", "sweep_every", "localize_every", "windows", "mask_side",
                  "realism_every")  # fmt: skip
        for name in counts:
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        from retrieval.train_config import PRESETS

        for name in ("descriptor_preset", "localization_preset"):
            if getattr(self, name) not in PRESETS:
                raise ConfigError(f"{name} {getattr(self, name)!r} is not one of {sorted(PRESETS)}")
        if self.localization_epochs < 1:
            raise ConfigError(f"localization_epochs must be >= 1, got {self.localization_epochs}")
        if self.localization_z_max_m:  # a band that is no band: said before the world is built
            try:
                self.tall_band()
            except ConfigError as err:
                raise ConfigError(
                    f"localization_z_max_m {self.localization_z_max_m:g}: {err}"
                ) from err
        if min(self.ms_sweep, default=1) < 1 or min(self.th_sweep, default=1.0) <= 0:
            raise ConfigError(f"ms_sweep {self.ms_sweep} and th_sweep {self.th_sweep} must be > 0")
        bad = [p for p in self.pairs if not all(p.partition(":")[::2])]
        if bad:
            raise ConfigError(f"pairs must read MAP:LIVE (e.g. 2012-01-22:2012-03-31), got {bad}")
        if self.data and not Path(self.data).is_dir():
            raise ConfigError(f"data {self.data}: does not exist (give a dataset root folder)")

    def band(self) -> PreprocessConfig:
        """The diagnosed localizers' stacks: the default preset (above the terrain if asked)."""
        return PreprocessConfig(terrain_cell_m=self.terrain_cell_m)

    def tall_band(self) -> PreprocessConfig:
        """The localization descriptor's stacks: the default preset up to ``localization_z_max_m``."""
        return PreprocessConfig(
            z_max_m=self.localization_z_max_m, terrain_cell_m=self.terrain_cell_m
        )


DEMO_PRESETS: dict[str, dict[str, Any]] = {
    "full": {},
    "quick": {
        "size": "tiny",
        "realism_every": 12,
        "study_sides": (25, 75),
        "classifier_epochs": 6,
        "descriptor_epochs": 2,
        "localization_epochs": 1,
        "finetune_epochs": 1,
        "train_every": 1,
        "live_every": 6,
        "sweep_every": 12,
        "windows": 16,
        "ms_sweep": (25, 50, 75),
        "th_sweep": (8.0, 20.0, 40.0),
        "query_fractions": (0.1, 0.3),
        "multimap": False,
        "change_net_steps": 20,
    },
}


def demo_config(preset: str = "full", **overrides: Any) -> DemoConfig:
    return from_dict(DemoConfig, {**to_dict(DemoConfig()), **DEMO_PRESETS[preset], **overrides})
