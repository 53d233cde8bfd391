"""The project's base layer.

Errors, atomic writes, the ontology, the 0.5 rule and metrics, geometry, config lookup. It
imports nothing else of fewshot_seg (docs/architecture.md).
"""
