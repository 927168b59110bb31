"""Module paths from before the stage sub-packages (issue 16) keep importing, with a warning.

``import toolkit.metrics`` finds ``toolkit.score.metrics`` and warns once; new code imports the
new path. One table for the three packages, so the moves are listed in one place.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import types
import warnings
from collections.abc import Sequence

#: old dotted path -> new dotted path.
MOVED: dict[str, str] = {
    "toolkit.config": "toolkit.core.config",
    "toolkit.errors": "toolkit.core.errors",
    "toolkit.io": "toolkit.core.io",
    "toolkit.runfolder": "toolkit.core.runfolder",
    "toolkit.geometry": "toolkit.core.geometry",
    "toolkit.parallel": "toolkit.core.parallel",
    "toolkit.scan": "toolkit.datasets.scan",
    "toolkit.info": "toolkit.datasets.info",
    "toolkit.images": "toolkit.image.camera",
    "toolkit.bev": "toolkit.image.bev",
    "toolkit.scancontext": "toolkit.image.scancontext",
    "toolkit.stacks": "toolkit.image.stacks",
    "toolkit.preprocess": "toolkit.image.preprocess",
    "toolkit.places": "toolkit.image.places",
    "toolkit.masks": "toolkit.image.masks",
    "toolkit.groundtruth": "toolkit.truth.groundtruth",
    "toolkit.registration": "toolkit.truth.registration",
    "toolkit.metrics": "toolkit.score.metrics",
    "toolkit.bootstrap": "toolkit.score.bootstrap",
    "toolkit.training": "toolkit.learn.training",
    "toolkit.checkpoint": "toolkit.learn.checkpoint",
    "toolkit.augment": "toolkit.learn.augment",
    "toolkit.inputs": "toolkit.learn.inputs",
    "toolkit.splits": "toolkit.learn.splits",
    "toolkit.plotting": "toolkit.render.plotting",
    "toolkit.report": "toolkit.render.report",
    "diagnosis.classifier": "diagnosis.localizer.classifier",
    "diagnosis.train_classifier": "diagnosis.localizer.train_classifier",
    "diagnosis.maps": "diagnosis.localizer.maps",
    "diagnosis.localization": "diagnosis.localizer.localization",
    "diagnosis.engine": "diagnosis.evidence.engine",
    "diagnosis.twin": "diagnosis.evidence.twin",
    "diagnosis.study": "diagnosis.evidence.study",
    "diagnosis.baselines": "diagnosis.evidence.baselines",
    "diagnosis.wfm": "diagnosis.change.wfm",
    "diagnosis.dsl": "diagnosis.change.dsl",
    "diagnosis.fusion": "diagnosis.change.fusion",
    "diagnosis.detect": "diagnosis.change.detect",
    "diagnosis.multimap": "diagnosis.change.multimap",
    "diagnosis.compare": "diagnosis.change.compare",
    "diagnosis.scoring": "diagnosis.score.scoring",
    "diagnosis.protocol": "diagnosis.score.protocol",
    "diagnosis.experiments": "diagnosis.score.experiments",
    "diagnosis.demo_report": "diagnosis.report.demo_report",
    "diagnosis.detection_report": "diagnosis.report.detection_report",
}


class _MovedFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Resolves an old path to the module at its new one (the same module object)."""

    def find_spec(
        self,
        fullname: str,
        path: Sequence[str] | None = None,
        target: types.ModuleType | None = None,
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        new = MOVED[spec.name]
        warnings.warn(
            f"{spec.name} moved to {new}; import it from there", DeprecationWarning, stacklevel=2
        )
        return importlib.import_module(new)

    def exec_module(self, module: types.ModuleType) -> None:
        """Nothing to run: the module at the new path is already executed."""


def install() -> None:
    """Put the finder last on ``sys.meta_path`` (once): real modules are always found first."""
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.append(_MovedFinder())
