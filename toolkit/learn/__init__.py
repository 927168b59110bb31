"""Training infrastructure shared by both localizers: the trainer, checkpoints, augmentation, input records, splits."""
