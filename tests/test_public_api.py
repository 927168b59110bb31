"""The public surface: each package's ``__all__``, listed here so that a change to it is
deliberate; every name resolves (lazily: importing a package imports no torch, open3d or
faiss); no public name hides a sub-module of its package."""

from __future__ import annotations

import importlib
import json
import pkgutil
import subprocess
import sys

import pytest

#: package -> its __all__ (sorted). Add or remove a name here when the surface changes.
SURFACE: dict[str, list[str]] = {
    "toolkit": [
        "BEVConfig", "ConfigError", "DatasetError", "ImageFolderConfig", "ImageStack",
        "MapdiagError", "PlaceConfig", "PlaceTable", "PreprocessConfig", "PreprocessResult",
        "Scan", "Session", "SimConfig", "SplitConfig", "TrainConfig", "detect_format",
        "from_dict", "list_sessions", "load_truth", "map_splits", "open_session", "open_stacks",
        "preprocess", "read_image_folder", "replace", "sim_config", "simulate", "to_dict",
    ],
    "toolkit.datasets": [
        "READERS", "Reader", "check_simulation_finished", "detect_format", "list_sessions",
        "open_session", "simulation_state",
    ],
    "toolkit.sim": [
        "MAP_SEASON", "ObjectRecord", "Pedestrians", "SEASONS", "SEASON_LABELS", "SIM_PRESETS",
        "SimConfig", "SimSummary", "World", "WorldTruth", "load_true_poses", "load_truth",
        "load_world", "render_world", "season_name", "sim_config", "simulate",
    ],
    "toolkit.score": [
        "CellScores", "Interval", "PointScores", "RegionScores", "agreement",
        "average_precision", "cell_level", "interpolated_ap", "oracle_scores",
        "paired_bootstrap", "point_level", "precision_recall_curve", "random_scores",
        "region_level", "resample",
    ],
    "toolkit.render": ["Report", "plot_change_examples", "plot_pr_curves", "write_report"],
    "retrieval": [
        "DescriptorConfig", "DescriptorIndex", "DescriptorTrainConfig", "IndexConfig",
        "LossConfig", "MapIndexConfig", "OcclusionConfig", "PairConfig", "RetrievalLocalizer",
        "build_index", "build_map_index", "descriptor_config", "embed_stack", "load_descriptor",
        "mine_pairs", "occlusion_heatmap", "plot_occlusion", "plot_recall_curves",
        "recall_at_n", "render_recall_table", "train_descriptor",
    ],
    "diagnosis": [
        "ClassifierConfig", "ClassifierLocalizer", "DSLConfig", "DemoConfig", "DetectConfig",
        "Detection", "EVIDENCE", "EvidenceConfig", "FusionConfig", "LiveConfig",
        "LocalizeConfig", "Localizer", "MaintenanceConfig", "MultiMapConfig", "ProtocolConfig",
        "SelectConfig", "WFMConfig", "compare_localizers", "default_detect_config",
        "demo_config", "detect", "diagnose_maps", "diagnose_pair", "evaluate_localization",
        "fuse", "index_for_session", "load_localizer", "maintenance_experiment", "run_demo",
        "score_maps", "select_images", "train_classifier", "update_map", "wfm_preset",
    ],
    "diagnosis.evidence": ["EVIDENCE", "EvidenceConfig"],
    "diagnosis.localizer": ["Localizer"],
}  # fmt: skip

#: Resolves every public name in a fresh interpreter (another test may have imported a
#: deprecated module path such as ``toolkit.preprocess``, which Python then sets as the
#: package attribute of that name) and reports what the bare imports pulled in.
PROBE = """
import importlib, json, sys
import toolkit, retrieval, diagnosis
heavy = sorted(m for m in ("torch", "open3d", "faiss") if m in sys.modules)
wrong = []
for package in {packages!r}:
    module = importlib.import_module(package)
    public = getattr(module, "_PUBLIC", None)
    for name in module.__all__:
        value = getattr(module, name)
        if public is not None and value is not getattr(importlib.import_module(public[name]), name):
            wrong.append(package + "." + name)
print(json.dumps({{"heavy": heavy, "wrong": wrong}}))
"""


def test_the_surface_is_the_listed_one() -> None:
    for package, names in SURFACE.items():
        module = importlib.import_module(package)
        assert sorted(module.__all__) == names, package
        assert len(set(module.__all__)) == len(module.__all__), f"{package}: a name twice"


def test_every_public_name_resolves_and_import_is_cheap() -> None:
    code = PROBE.format(packages=list(SURFACE))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result == {"heavy": [], "wrong": []}


@pytest.mark.parametrize("package", ["toolkit", "retrieval", "diagnosis"])
def test_top_level_packages_are_lazy(package: str) -> None:
    module = importlib.import_module(package)
    assert sorted(dir(module)) == sorted(module.__all__)
    with pytest.raises(AttributeError, match="has no attribute 'no_such_name'"):
        module.no_such_name  # noqa: B018


@pytest.mark.parametrize("package", sorted(SURFACE))
def test_no_public_name_hides_a_submodule(package: str) -> None:
    module = importlib.import_module(package)
    submodules = {info.name for info in pkgutil.iter_modules(module.__path__)}
    assert not submodules & set(module.__all__)
