"""Change maps: WFM and DSL detection, fusion, the detect step, multi-map mutual diagnosis, classifier vs retrieval."""
