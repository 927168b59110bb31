"""mapdiag toolkit: scans and sessions, representations, places, the synthetic world, metrics, IO.

The lowest layer: imports neither ``retrieval`` nor ``diagnosis``.
"""

__version__ = "0.1.0"

from toolkit.core.moved import install as _install_moved

_install_moved()  # old module paths (before the stage sub-packages) import, with a warning
