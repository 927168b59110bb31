"""mapdiag retrieval: the ConLocGAN-style Siamese descriptor, pair mining, faiss database and the
retrieval localizer. Imports ``toolkit`` only; never ``diagnosis``.

The names below are the public surface; each is imported on first use (``import retrieval``
imports no torch and no faiss).
"""

from toolkit.core.exports import lazy_attributes
from toolkit.core.moved import install as _install_moved

_install_moved()  # old module paths (before the stage sub-packages) import, with a warning

#: public name -> the module that defines it.
_PUBLIC = {
    # training the descriptor
    "train_descriptor": "retrieval.train",
    "descriptor_config": "retrieval.train_config",
    "DescriptorTrainConfig": "retrieval.train_config",
    "DescriptorConfig": "retrieval.descriptor",
    "LossConfig": "retrieval.losses",
    "PairConfig": "retrieval.pairs",
    "mine_pairs": "retrieval.pairs",
    # using it
    "load_descriptor": "retrieval.embed",
    "embed_stack": "retrieval.embed",
    "IndexConfig": "retrieval.index",
    "DescriptorIndex": "retrieval.index",
    "build_index": "retrieval.index",
    "MapIndexConfig": "retrieval.index_map",
    "build_map_index": "retrieval.index_map",
    "RetrievalLocalizer": "retrieval.localizer",
    # measuring it
    "recall_at_n": "retrieval.evaluate",
    "render_recall_table": "retrieval.evaluate",
    "plot_recall_curves": "retrieval.evaluate",
    "OcclusionConfig": "retrieval.occlusion",
    "occlusion_heatmap": "retrieval.occlusion",
    "plot_occlusion": "retrieval.occlusion",
}
__all__ = list(_PUBLIC)
__getattr__, __dir__ = lazy_attributes(__name__, _PUBLIC)
