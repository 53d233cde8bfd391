"""Choosing what to label next (`fewshot select`).

Per-frame signals, ranking, novelty, the selection run, its outputs and pre-annotations.
"""
