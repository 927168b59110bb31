"""Scans to images on disk: BEV and Scan Context images, image stacks, the preprocess step, place classes, query masks."""
