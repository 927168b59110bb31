"""``python -m diagnosis.cli`` (e.g. under ``torchrun -m``) is ``mapdiag``."""

from diagnosis.cli import main

raise SystemExit(main())
