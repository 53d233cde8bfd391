"""The learning-rate schedule of a training run: mmengine's ``PolyLR``, per optimizer step."""

from __future__ import annotations


def poly_lr(base: float, *, min_lr: float, power: float, iteration: int, total: int) -> float:
    """Mmengine's ``PolyLR`` per iteration: ``(base - min) * (1 - it / T) ** power + min``.

    ``iteration``: the optimizer steps done before this one, of ``total``. The horizon
    ``T = total - 1`` is mmengine's ``end - begin - 1``: the first step runs at ``base``, the
    last at ``min`` (mmengine's recursion gives the same to float64 rounding).
    """
    if total <= 1:
        return base
    progress = min(iteration / (total - 1), 1.0)
    return (base - min_lr) * (1.0 - progress) ** power + min_lr
