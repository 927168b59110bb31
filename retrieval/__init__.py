"""mapdiag retrieval: the ConLocGAN-style Siamese descriptor, pair mining, faiss database and the
retrieval localizer. Imports ``toolkit`` only; never ``diagnosis``."""

from toolkit.core.moved import install as _install_moved

_install_moved()  # old module paths (before the stage sub-packages) import, with a warning
