"""mapdiag toolkit: scans and sessions, representations, places, the synthetic world, metrics, IO.

The lowest layer: imports neither ``retrieval`` nor ``diagnosis``.
"""

__version__ = "0.1.0"
