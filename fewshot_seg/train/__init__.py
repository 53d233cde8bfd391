"""Fine-tuning Segmenter on sparse labels: configs, compositions, data, loss, loop."""

from fewshot_seg.train.composition import Composition, compose
from fewshot_seg.train.config import TrainConfig, load_train_config
from fewshot_seg.train.loop import TrainResult
from fewshot_seg.train.start import train_run

__all__ = [
    "Composition",
    "TrainConfig",
    "TrainResult",
    "compose",
    "load_train_config",
    "train_run",
]
