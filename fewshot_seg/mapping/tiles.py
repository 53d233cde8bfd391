"""Window tiles: the voxels ``fewshot map`` flushes to disk as the vehicle moves on.

A tile is one Parquet file of partial voxel states (one row per voxel: packed key, hits,
range (uint16 cm), the fusion rule's class state (``label``, the range rule's packed class
and confidence, or the baselines' ``c0..c{C-1}``) and, for ``average``, the count). The
tiles live in the map folder's temporary directory while the map is built and are merged
back (:func:`fewshot_seg.mapping.fusion.merge_states`) before the map is written; they are
not part of the map folder's format.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from fewshot_seg.mapping import fusion
from fewshot_seg.mapping.voxel_map import VoxelState


class TileStore:
    """The tiles flushed during one map build, in a folder of their own.

    Attributes:
        folder: where the tiles are written (created here; removed by :meth:`merge`).
        num_classes: C, the columns ``c0..c{C-1}`` of each tile.
        method: the fusion rule (its class-state dtype; ``average`` keeps a count).
        paths: the tiles written so far, in order.
    """

    def __init__(self, folder: Path, num_classes: int, method: str) -> None:
        self.folder = folder
        self.num_classes = num_classes
        self.method = method
        self.paths: list[Path] = []
        folder.mkdir()

    def __len__(self) -> int:
        return len(self.paths)

    def write(self, state: VoxelState) -> None:
        """Write the flushed voxels ``state`` as the next tile (nothing when empty)."""
        if not len(state):
            return
        path = self.folder / f"tile_{len(self.paths):05d}.parquet"
        columns = {"key": state.keys, "hits": state.hits, "range": state.range}
        if state.conf.ndim == 1:
            columns["label"] = state.conf
        else:
            for c in range(state.conf.shape[1]):
                columns[f"c{c}"] = state.conf[:, c]
        if state.count is not None:
            columns["count"] = state.count
        pq.write_table(pa.table(columns), path, compression="lz4")
        self.paths.append(path)

    def read(self, path: Path) -> VoxelState:
        """The partial voxel state of the tile ``path``."""
        table = pq.read_table(path)
        if self.method == "range":
            conf = table["label"].to_numpy()
        else:
            columns = [table[f"c{c}"].to_numpy() for c in range(self.num_classes)]
            conf = np.stack(columns, axis=1).astype(fusion.state_dtype(self.method))
        count = table["count"].to_numpy() if self.method == "average" else None
        return VoxelState(
            table["key"].to_numpy(),
            table["hits"].to_numpy(),
            table["range"].to_numpy(),
            conf,
            count,
        )

    def merge(self, in_memory: VoxelState) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The whole map's state: ``in_memory`` and every tile merged by voxel key.

        The tiles and their folder are removed afterwards. The states are merged in the
        order they were measured (the tiles, then the map still in memory), so that equal
        ranges keep the first measurement as the kernel does.

        Returns:
            ``(keys, hits, ranges, conf)``: (V,) int64 packed voxel keys, (V,) hits, (V,)
            uint16 range (cm) of the closest measurement, the rule's class state.
        """
        states = [self.read(path) for path in self.paths] + [in_memory]
        average = self.method == "average"
        keys, hits, ranges, conf, _ = fusion.merge_states(
            self.method,
            np.concatenate([s.keys for s in states]),
            hits=np.concatenate([s.hits for s in states]),
            ranges=np.concatenate([s.range for s in states]),
            conf=np.concatenate([s.conf for s in states]),
            count=np.concatenate([s.count for s in states]) if average else None,
        )
        del states
        for path in self.paths:
            path.unlink()
        self.folder.rmdir()
        return keys, hits, ranges, conf
