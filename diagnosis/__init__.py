"""mapdiag diagnosis: the localizer protocol, the classifier localizer, masked queries, change
detection (WFM, DSL with relevance feedback), multi-map diagnosis, pipelines and the CLI.

The names below are the public surface (what ``mapdiag``'s commands and the notebooks call);
each is imported on first use, so ``import diagnosis`` and ``mapdiag --help`` stay fast.
"""

from toolkit.core.exports import lazy_attributes
from toolkit.core.moved import install as _install_moved

_install_moved()  # old module paths (before the stage sub-packages) import, with a warning

#: public name -> the module that defines it.
_PUBLIC = {
    # the demo
    "run_demo": "diagnosis.demo",
    "demo_config": "diagnosis.demo_settings",
    "DemoConfig": "diagnosis.demo_settings",
    # the localizers
    "Localizer": "diagnosis.localizer.protocol",
    "train_classifier": "diagnosis.localizer.train_classifier",
    "ClassifierConfig": "diagnosis.localizer.classifier",
    "ClassifierLocalizer": "diagnosis.localizer.classifier",
    "load_localizer": "diagnosis.localizer.maps",
    "index_for_session": "diagnosis.localizer.maps",
    "LocalizeConfig": "diagnosis.localizer.localization",
    "evaluate_localization": "diagnosis.localizer.localization",
    # evidence and change maps
    "EVIDENCE": "diagnosis.evidence.registry",
    "EvidenceConfig": "diagnosis.evidence.registry",
    "detect": "diagnosis.change.detect",
    "DetectConfig": "diagnosis.change.detect",
    "LiveConfig": "diagnosis.change.detect",
    "Detection": "diagnosis.change.detect",
    "WFMConfig": "diagnosis.change.wfm",
    "wfm_preset": "diagnosis.change.wfm",
    "DSLConfig": "diagnosis.change.dsl",
    "FusionConfig": "diagnosis.change.fusion",
    "fuse": "diagnosis.change.fusion",
    "MultiMapConfig": "diagnosis.change.multimap",
    "diagnose_maps": "diagnosis.change.multimap",
    "compare_localizers": "diagnosis.change.compare",
    # scoring
    "diagnose_pair": "diagnosis.score.experiments",
    "default_detect_config": "diagnosis.score.experiments",
    "ProtocolConfig": "diagnosis.score.protocol",
    "score_maps": "diagnosis.score.protocol",
    # map maintenance
    "update_map": "diagnosis.update.pipeline",
    "SelectConfig": "diagnosis.update.selection",
    "select_images": "diagnosis.update.selection",
    "MaintenanceConfig": "diagnosis.update.experiment",
    "maintenance_experiment": "diagnosis.update.experiment",
}
__all__ = list(_PUBLIC)
__getattr__, __dir__ = lazy_attributes(__name__, _PUBLIC)
