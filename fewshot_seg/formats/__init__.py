"""On-disk contracts, each reader beside its writer.

Dataset folder, label images, log folder, map folder, run folder (docs/formats.md). Depends on
:mod:`fewshot_seg.core` only.
"""
