"""Evaluating many orientations on both cores.

Each orientation's C-obstacle is rasterised and labelled independently, so the work
splits into chunks of orientations handed to worker processes.  The pool is started with
the ``forkserver`` method (safe in a multi-threaded process such as the ROS node) on first
use and kept for later queries.  ``CAGE_ROS_WORKERS`` sets the number of workers
(default: the number of CPUs, at most 4; 1 disables the pool).
"""

from __future__ import annotations

import atexit
import multiprocessing
import os
import threading
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from .cobstacle import VoxelGrid, rasterize
from .connectivity import OrientationSlice, summarize

#: below this many orientations the pool's overhead is not worth it
MIN_PARALLEL = 12

_pool: ProcessPoolExecutor | None = None
_pool_lock = threading.Lock()


def worker_count() -> int:
    env = os.environ.get("CAGE_ROS_WORKERS", "").strip()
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
            ctx = multiprocessing.get_context("forkserver")
            _pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
            atexit.register(shutdown)
        return _pool


def shutdown() -> None:
    """Stop the worker pool (it restarts on the next parallel evaluation)."""
    global _pool
    with _pool_lock:
        if _pool is not None:
            _pool.shutdown(wait=False, cancel_futures=True)
            _pool = None


def _chunk(args) -> list[OrientationSlice]:
    hand, obj, grid, rotations, grow = args
    return [summarize(rasterize(hand, obj, r, grid, grow=grow)) for r in rotations]


def evaluate_slices(hand, obj, grid: VoxelGrid, rotations: np.ndarray, grow: float = 0.0,
                    progress=None, workers: int | None = None) -> list[OrientationSlice]:
    """:func:`summarize` ∘ :func:`rasterize` for each rotation (3, 3), in order."""
    rotations = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)
    total = len(rotations)
    workers = worker_count() if workers is None else workers
    out: list[OrientationSlice] = []
    if workers <= 1 or total < MIN_PARALLEL:
        for i, r in enumerate(rotations):
            out.append(summarize(rasterize(hand, obj, r, grid, grow=grow)))
            if progress is not None:
                progress(i + 1, total)
        return out
    pool = _get_pool(workers)
    size = max(1, min(16, total // (4 * workers)))
    chunks = [rotations[k:k + size] for k in range(0, total, size)]
    try:
        futures = [pool.submit(_chunk, (hand, obj, grid, c, grow)) for c in chunks]
        for f in futures:
            out.extend(f.result())
            if progress is not None:
                progress(len(out), total)
    except Exception:
        shutdown()  # a broken pool (a worker died): fall back to this process
        out = [summarize(rasterize(hand, obj, r, grid, grow=grow)) for r in rotations]
    return out
