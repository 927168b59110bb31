"""mapdiag toolkit: scans and sessions, representations, places, the synthetic world, metrics, IO.

The lowest layer: imports neither ``retrieval`` nor ``diagnosis``. The names below are the
public surface (what the CLI, the demo and the notebooks call); each is imported on first use,
so ``import toolkit`` stays cheap (no torch, no open3d).
"""

from toolkit.core.exports import lazy_attributes
from toolkit.core.moved import install as _install_moved

__version__ = "0.1.0"

_install_moved()  # old module paths (before the stage sub-packages) import, with a warning

#: public name -> the module that defines it.
_PUBLIC = {
    # datasets: scans and sessions
    "open_session": "toolkit.datasets",
    "list_sessions": "toolkit.datasets",
    "detect_format": "toolkit.datasets",
    "Scan": "toolkit.datasets.scan",
    "Session": "toolkit.datasets.scan",
    # the synthetic world
    "simulate": "toolkit.sim",
    "sim_config": "toolkit.sim",
    "SimConfig": "toolkit.sim",
    "load_truth": "toolkit.sim",
    # images on disk
    "preprocess": "toolkit.image.preprocess",
    "open_stacks": "toolkit.image.preprocess",
    "PreprocessConfig": "toolkit.image.preprocess",
    "PreprocessResult": "toolkit.image.preprocess",
    "ImageStack": "toolkit.image.stacks",
    "BEVConfig": "toolkit.image.bev",
    "PlaceConfig": "toolkit.image.places",
    "PlaceTable": "toolkit.image.places",
    "ImageFolderConfig": "toolkit.image.camera",
    "read_image_folder": "toolkit.image.camera",
    # training infrastructure
    "TrainConfig": "toolkit.learn.training",
    "SplitConfig": "toolkit.learn.splits",
    "map_splits": "toolkit.learn.splits",
    # configuration and errors
    "replace": "toolkit.core.config",
    "to_dict": "toolkit.core.config",
    "from_dict": "toolkit.core.config",
    "MapdiagError": "toolkit.core.errors",
    "ConfigError": "toolkit.core.errors",
    "DatasetError": "toolkit.core.errors",
}
__all__ = list(_PUBLIC)
__getattr__, __dir__ = lazy_attributes(__name__, _PUBLIC)
