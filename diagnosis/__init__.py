"""mapdiag diagnosis: the localizer protocol, the classifier localizer, masked queries, change
detection (WFM, DSL with relevance feedback), multi-map diagnosis, pipelines and the CLI."""

from toolkit.core.moved import install as _install_moved

_install_moved()  # old module paths (before the stage sub-packages) import, with a warning
