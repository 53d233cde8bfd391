"""Labels from people.

Ingesting labelling-tool exports into dataset folders (:mod:`~fewshot_seg.labels.ingest`),
simulating the paper's sparse coarse labelling from dense labels
(:mod:`~fewshot_seg.labels.sparsify`) and overlays to check labels by eye
(:mod:`~fewshot_seg.labels.show`).
"""
