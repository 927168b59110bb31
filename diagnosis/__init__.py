"""mapdiag diagnosis: the localizer protocol, the classifier localizer, masked queries, change
detection (WFM, DSL with relevance feedback), multi-map diagnosis, pipelines and the CLI."""
