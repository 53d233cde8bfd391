"""Dataset folders (DESIGN section 4), label images, remapping of source datasets, stats."""

from fewshot_seg.data.dataset import (
    MANIFEST_COLUMNS,
    Dataset,
    DatasetInfo,
    DatasetWriter,
    Sample,
    read_dataset,
)

__all__ = ["MANIFEST_COLUMNS", "Dataset", "DatasetInfo", "DatasetWriter", "Sample", "read_dataset"]
