"""
Evaluating many orientations on both cores.

Each orientation's C-obstacle is rasterised and labelled independently, so the work
splits into chunks of orientations handed to worker processes.  The pool is started with
the ``forkserver`` method (safe in a multi-threaded process such as the ROS node) and kept
for later queries.  ``CAGE_ROS_WORKERS`` sets the number of workers (default: the number of
CPUs, at most 4; 1 disables the pool).

Starting the pool costs a fresh process more than a small evaluation does (each worker
imports numpy and the engine: 0.3-1 s, against ≈ 0.02-0.05 s per orientation at 1 mm
voxels), so it is started only by :func:`warm_up` (the node does so at start-up), by an
evaluation of at least :data:`COLD_POOL_MIN` orientations, or once this process has
evaluated that many orientations itself (a long query made of small batches).  Until then,
evaluations run in the calling process: a one-shot ``cage-ros check`` of a small query never
waits for workers.  Results are the same either way (each orientation is evaluated
by the same function).
"""

from __future__ import annotations

import atexit
import os
import threading
from typing import TYPE_CHECKING

import numpy as np

from .cobstacle import rasterize, VoxelGrid
from .connectivity import OrientationSlice, summarize

#: below this many orientations the pool's overhead is not worth it
MIN_PARALLEL = 12
#: an evaluation of fewer orientations than this runs in the calling process unless the pool
#: is already started (its start-up would cost more than the evaluation)
COLD_POOL_MIN = 64

if TYPE_CHECKING:  # imported when a pool starts: a process that never needs one skips it
    from concurrent.futures import ProcessPoolExecutor

_pool: ProcessPoolExecutor | None = None
_pool_lock = threading.Lock()
#: orientations evaluated in this process because the pool was not started
_inline_evaluated = 0


def worker_count() -> int:
    env = os.environ.get('CAGE_ROS_WORKERS', '').strip()
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            pass
    return max(1, min(4, os.cpu_count() or 1))


def _get_pool(workers: int) -> ProcessPoolExecutor:
    global _pool
    with _pool_lock:
        if _pool is None:
            from concurrent.futures import ProcessPoolExecutor
            import multiprocessing

            ctx = multiprocessing.get_context('forkserver')
            _pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
            atexit.register(shutdown)
        return _pool


def pool_started() -> bool:
    """Whether the worker pool is running (or starting)."""
    with _pool_lock:
        return _pool is not None


def get_pool(workers: int | None = None) -> ProcessPoolExecutor:
    """
    Return the engine's worker pool.

    Return the engine's worker pool (started on first use with ``workers`` processes, default
    :func:`worker_count`, and kept); :mod:`cage_ros.api` sends whole queries to it.
    """
    return _get_pool(worker_count() if workers is None else workers)


def worker_peak_rss() -> int:
    """Largest peak resident memory (bytes) among the live worker processes (Linux), else 0."""
    with _pool_lock:
        procs = list(getattr(_pool, '_processes', {}).values()) if _pool is not None else []
    peak = 0
    for proc in procs:
        try:
            with open(f'/proc/{proc.pid}/status') as fh:
                for line in fh:
                    if line.startswith('VmHWM:'):
                        peak = max(peak, int(line.split()[1]) * 1024)
        except OSError:
            continue
    return peak


def shutdown(wait: bool = False) -> None:
    """Stop the worker pool (it restarts on the next parallel evaluation)."""
    global _pool
    with _pool_lock:
        if _pool is not None:
            _pool.shutdown(wait=wait, cancel_futures=True)
            _pool = None


def _chunk(args) -> list[OrientationSlice]:
    hand, obj, grid, rotations, grow = args
    return [summarize(rasterize(hand, obj, r, grid, grow=grow)) for r in rotations]


def evaluate_slices(hand, obj, grid: VoxelGrid, rotations: np.ndarray, grow: float = 0.0,
                    progress=None, workers: int | None = None) -> list[OrientationSlice]:
    """
    :func:`summarize` ∘ :func:`rasterize` for each rotation (3, 3), in order.

    On the worker pool when there are at least :data:`MIN_PARALLEL` rotations and the pool
    is started, or its start pays (:data:`COLD_POOL_MIN` rotations now or evaluated in this
    process so far, or ``workers`` given explicitly); otherwise in this process.
    """
    global _inline_evaluated
    rotations = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)
    total = len(rotations)
    explicit = workers is not None
    workers = worker_count() if workers is None else workers
    out: list[OrientationSlice] = []
    start_pays = explicit or total >= COLD_POOL_MIN or _inline_evaluated >= COLD_POOL_MIN
    if workers <= 1 or total < MIN_PARALLEL or not (start_pays or pool_started()):
        if workers > 1:
            with _pool_lock:
                _inline_evaluated += total
        for i, r in enumerate(rotations):
            out.append(summarize(rasterize(hand, obj, r, grid, grow=grow)))
            if progress is not None:
                progress(i + 1, total)
        return out
    from concurrent.futures.process import BrokenProcessPool

    pool = _get_pool(workers)
    size = max(1, min(16, total // (4 * workers)))
    chunks = [rotations[k:k + size] for k in range(0, total, size)]
    futures = []
    try:
        futures = [pool.submit(_chunk, (hand, obj, grid, c, grow)) for c in chunks]
        for f in futures:
            try:
                out.extend(f.result())
            except BrokenProcessPool:
                shutdown()  # a worker died: finish in this process
                done = len(out)
                out.extend(summarize(rasterize(hand, obj, r, grid,
                                               grow=grow)) for r in rotations[done:])
                return out
            if progress is not None:
                progress(len(out), total)
    finally:
        for f in futures:
            f.cancel()  # leaving early (an exception from progress, say): drop queued chunks
    return out


def _noop(_=None) -> int:
    return os.getpid()


def warm_up(workers: int | None = None) -> None:
    """Start the worker pool now (its first use otherwise pays for the start-up)."""
    workers = worker_count() if workers is None else workers
    if workers > 1:
        pool = _get_pool(workers)
        list(pool.map(_noop, range(workers)))
