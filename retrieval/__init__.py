"""mapdiag retrieval: the ConLocGAN-style Siamese descriptor, pair mining, faiss database and the
retrieval localizer. Imports ``toolkit`` only; never ``diagnosis``."""
