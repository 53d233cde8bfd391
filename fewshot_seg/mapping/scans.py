"""A log's scans read, moved to the world and projected into the cameras, ahead of fusion.

`fewshot map` fuses the scans in time order; reading a scan, moving it to the world and
projecting it into every camera (compiled code that releases the GIL, and file reads) do not
depend on the map, so a worker thread prepares the next ones while the map fuses this one:
on two cores the two halves overlap, and the order of fusion (so the map) is that of a plain
loop. Only the worker touches the projector and its frame caches.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from fewshot_seg.core.geometry import scan_to_world
from fewshot_seg.formats.logs.folder import LogFolder, ScanRef, read_scan
from fewshot_seg.mapping.projection import CameraProjector
from fewshot_seg.mapping.terrain import SurfaceRule

#: A prepared scan: (N, 3) float64 world points (m), the invalid points dropped, (N, C)
#: float32 class probabilities (None without semantics), the (4, 4) world-from-vehicle pose,
#: the returns above the terrain that lost a surface class as their most likely one.
Prepared = tuple[np.ndarray, int, "np.ndarray | None", np.ndarray, int]


def prepare_scan(
    log: LogFolder,
    projector: CameraProjector | None,
    scan: ScanRef,
    *,
    surface: SurfaceRule | None = None,
) -> Prepared | None:
    """One scan ready to fuse; None when the pose track does not cover its stamp.

    ``surface``: the rule that returns above the terrain take no surface class (None: off).
    """
    if not log.poses.covers(scan.stamp):
        return None
    scan_points = read_scan(scan.path)
    T_world_vehicle = log.poses.at(scan.stamp)
    world = scan_to_world(scan_points, T_world_vehicle @ log.calibration.lidars[scan.lidar])
    probs = None
    relabelled = 0
    if projector is not None:
        probs = projector.probabilities(world, scan.stamp, T_world_vehicle)
        if surface is not None:
            relabelled = surface.apply(probs, world, T_world_vehicle[:3, 3])
    return world, len(scan_points) - len(world), probs, T_world_vehicle, relabelled


def prepared_scans(
    log: LogFolder,
    projector: CameraProjector | None,
    *,
    lookahead: int,
    surface: SurfaceRule | None = None,
) -> Iterator[tuple[ScanRef, Prepared | None]]:
    """Every scan in time order with :func:`prepare_scan`'s result.

    Args:
        log: the log.
        projector: the cameras' semantics (None: geometry only).
        lookahead: scans prepared ahead in a worker thread; 0 prepares each in the caller's
            thread (one thread: what a profiler follows).
        surface: see :func:`prepare_scan`.

    A stop or an error of the consumer cancels what is queued and waits for the scan in hand.
    """
    if lookahead <= 0:
        for scan in log.iter_scans():
            yield scan, prepare_scan(log, projector, scan, surface=surface)
        return
    pending: deque[tuple[ScanRef, Future[Prepared | None]]] = deque()
    with ThreadPoolExecutor(1, thread_name_prefix="fewshot-map") as pool:
        try:
            for scan in log.iter_scans():
                pending.append(
                    (scan, pool.submit(prepare_scan, log, projector, scan, surface=surface))
                )
                if len(pending) > lookahead:
                    ref, future = pending.popleft()
                    yield ref, future.result()
            while pending:
                ref, future = pending.popleft()
                yield ref, future.result()
        finally:
            for _, future in pending:
                future.cancel()
