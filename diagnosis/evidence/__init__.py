"""What counts as evidence of change: the registry of evidence kinds, the masked-query engine, map twins, the per-window study, no-localizer baselines."""

from toolkit.core.exports import lazy_attributes

_PUBLIC = {
    "EVIDENCE": "diagnosis.evidence.registry",
    "EvidenceConfig": "diagnosis.evidence.registry",
}
__all__ = list(_PUBLIC)
__getattr__, __dir__ = lazy_attributes(__name__, _PUBLIC)
