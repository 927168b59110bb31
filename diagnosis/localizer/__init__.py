"""The localizers a detector diagnoses: the protocol, the classifier (and its training), one localizer per map, localization quality."""

from toolkit.core.exports import lazy_attributes

_PUBLIC = {"Localizer": "diagnosis.localizer.protocol"}
__all__ = list(_PUBLIC)
__getattr__, __dir__ = lazy_attributes(__name__, _PUBLIC)
