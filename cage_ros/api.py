"""
The public Python API: load a hand once, check many (posture, object pose) queries.

::

    from cage_ros import CageChecker

    checker = CageChecker("paper", {"type": "box", "dimensions": [0.02, 0.02, 0.02]},
                          grid={"voxel_size": 0.001, "orientations": 4608})
    r = checker.check({"finger0_joint1": 0.8727}, ([0.0, 0.0, 0.015], [0, 0, 0, 1]))
    r.verdict, r.certified, r.free_components, r.escape_path_length
    for r in checker.check_many(queries):     # Query objects, in order, on all cores
        ...

A :class:`CageChecker` holds the hand (``"paper"``, a URDF path, or a
:class:`cage_ros.model.hand.Hand`), the object, the grid and the mode.  Every answer comes from
:func:`cage_ros.engine.query.check_cage`, the engine behind ``cage-ros check`` and the node; a
:class:`CheckResult` has the fields of ``cage_ros_interfaces/msg/CageVerdict`` (without the
header) plus ``orientations_evaluated`` and ``mode``.

What is reused between queries: the hand (its URDF is read once), the orientation grids and
their hulls (cached per process), the engine's evaluation cache (a query that moves only
the object reuses its C-obstacle), and the worker processes: :meth:`CageChecker.check_many`
sends chunks of queries to the engine's worker pool (:mod:`cage_ros.engine.parallel`), where each
worker builds the checker once and keeps it, so the machine's cores check different
queries at once.  Units: metres, radians (metres for prismatic joints), m³, seconds;
quaternions are (x, y, z, w) in the hand's base frame.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from itertools import islice
import math
import os
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence, Union
import uuid

import numpy as np

from .engine.query import check_cage, normalize_quaternion
from .engine.result import (
    CageResult,
    DEFAULT_MEMORY_BUDGET,
    DEFAULT_MODE,
    DEFAULT_TIME_BUDGET,
    GridSpec,
    MODES,
    QueryError,
    Verdict,
)

#: a hand: ``"paper"``, a URDF file path, or a loaded :class:`cage_ros.model.hand.Hand`
HandLike = Union[str, os.PathLike, 'Hand']  # noqa: F821 - Hand is imported lazily
#: a pose: ``(position, orientation)``, 7 numbers ``x y z qx qy qz qw``, 3 numbers (identity
#: orientation), or a mapping ``{"position": [...], "orientation": [...]}``
PoseLike = Union[
    Sequence[float], tuple[Sequence[float], Sequence[float]], Mapping[str, Sequence[float]]
]

#: errors of a query that cannot be answered (reported per query by :meth:`check_many`)
QUERY_ERRORS: tuple[type[Exception], ...] = (QueryError, ValueError, TypeError)


@dataclass(frozen=True)
class Query:
    """
    One query of :meth:`CageChecker.check_many`.

    Joint positions by name (the others keep the hand's defaults) and the object's start pose
    (metres; quaternion x, y, z, w).
    """

    joints: Mapping[str, float] = field(default_factory=dict)
    position: Sequence[float] = (0.0, 0.0, 0.0)
    orientation: Sequence[float] = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class CheckResult:
    """
    The answer to one query: the fields of ``CageVerdict`` (units m, m³, s).

    ``verdict`` is a :class:`cage_ros.engine.result.Verdict`; ``escape_path`` a tuple of
    ``(position (3,), orientation (4,) x y z w)`` poses, empty unless the verdict is a
    checked ESCAPES.  ``error`` is true for a query that could not be answered (verdict
    ``UNKNOWN``, the reason in ``detail``).
    """

    verdict: Verdict
    certified: bool
    free_components: int
    caged_volume: float
    orientation_samples: int
    voxel_size: float
    escape_path: tuple[tuple[np.ndarray, np.ndarray], ...]
    compute_time: float
    detail: str
    orientations_evaluated: int = 0
    mode: str = DEFAULT_MODE
    error: bool = False

    @property
    def escape_path_length(self) -> float:
        """Length (m) of the escape path of the object's reference point (0 without a path)."""
        if len(self.escape_path) < 2:
            return 0.0
        p = np.array([pos for pos, _ in self.escape_path], dtype=float)
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())

    @classmethod
    def from_cage_result(cls, r: CageResult) -> 'CheckResult':
        return cls(verdict=Verdict(r.verdict), certified=bool(r.certified),
                   free_components=int(r.free_components), caged_volume=float(r.caged_volume),
                   orientation_samples=int(r.orientation_samples), voxel_size=float(r.voxel_size),
                   escape_path=tuple((np.asarray(p, float), np.asarray(q, float)) for p,
                                     q in r.escape_path),
                   compute_time=float(r.compute_time), detail=r.detail,
                   orientations_evaluated=int(r.orientations_evaluated), mode=r.mode)

    @classmethod
    def failed(cls, reason: str, grid: GridSpec | None = None, mode: str = DEFAULT_MODE,
               compute_time: float = 0.0) -> 'CheckResult':
        """
        Return the ``UNKNOWN`` answer of a query that cannot be answered.

        ``reason`` in ``detail``.
        """
        grid = grid or GridSpec()
        return cls(Verdict.UNKNOWN, False, 0, 0.0, int(grid.orientations), float(grid.voxel_size),
                   (),
                   compute_time, reason, 0, mode, error=True)


def as_pose(pose: PoseLike) -> tuple[np.ndarray, np.ndarray]:
    """``(position (3,), unit quaternion (4,))`` from any :data:`PoseLike`; raises QueryError."""
    if isinstance(pose, Mapping):
        unknown = set(pose) - {'position', 'orientation'}
        if unknown or 'position' not in pose:
            raise QueryError("a pose mapping has 'position' and optionally 'orientation', got "
                             f'keys {sorted(map(str, pose))}')
        position, orientation = pose['position'], pose.get('orientation', (0.0, 0.0, 0.0, 1.0))
    elif (isinstance(pose, (tuple, list)) and len(pose) == 2
          and all(isinstance(p, (Sequence, np.ndarray)) for p in pose)):
        position, orientation = pose
    else:
        flat = np.asarray(pose, dtype=float).reshape(-1)
        if flat.shape == (3,):
            position, orientation = flat, (0.0, 0.0, 0.0, 1.0)
        elif flat.shape == (7,):
            position, orientation = flat[:3], flat[3:]
        else:
            raise QueryError('a pose is (position, orientation), 7 numbers (x y z qx qy qz qw) '
                             'or 3 '
                             f'numbers, got {len(flat)} numbers')
    x = np.asarray(position, dtype=float).reshape(-1)
    if x.shape != (3,) or not np.all(np.isfinite(x)):
        raise QueryError(f'position must be 3 finite numbers (metres), got {x.tolist()}')
    return x, normalize_quaternion(orientation)


def _load_hand(hand: HandLike):
    from .model.hand import Hand, HandError

    if isinstance(hand, Hand):
        return hand
    if isinstance(hand, (str, os.PathLike)):
        try:
            return Hand.load(os.fspath(hand))
        except HandError as exc:
            raise QueryError(f'hand: {exc}') from None
    raise TypeError("hand must be 'paper', a URDF path or a cage_ros.model.hand.Hand, got "
                    f'{type(hand).__name__}')


def _load_object(obj, base_dir: Path | None = None):
    from .engine.objects import ObjectShape
    from .model.scene import parse_object, SceneError

    if isinstance(obj, ObjectShape):
        return obj
    if isinstance(obj, Mapping):
        try:
            return parse_object(dict(obj), base_dir)
        except SceneError as exc:
            raise QueryError(str(exc)) from None
    raise TypeError('object must be a cage_ros.engine.objects.ObjectShape or a scene-file mapping '
                    f"such as {{'type': 'box', 'dimensions': [0.02, 0.02, 0.02]}}, got "
                    f'{type(obj).__name__}')


def _grid_spec(grid) -> GridSpec:
    from .model.scene import parse_grid, SceneError

    if grid is None:
        return GridSpec()
    if isinstance(grid, GridSpec):
        grid.validate()
        return grid
    if isinstance(grid, Mapping):
        try:
            return parse_grid(dict(grid))
        except SceneError as exc:
            raise QueryError(str(exc)) from None
    raise TypeError("grid must be a GridSpec or a scene-file 'grid' mapping, got "
                    f'{type(grid).__name__}')


def answer(hand, joints: Mapping[str, float] | None, obj, position, orientation, grid: GridSpec,
           mode: str, time_budget: float, memory_budget: int) -> CheckResult:
    """
    One query through the engine.

    The hand's geometry at ``joints``, then :func:`cage_ros.engine.query.check_cage` (``hand`` a
    :class:`cage_ros.model.hand.Hand`). The one place where the API, ``cage-ros batch`` and the
    cluster workers call the engine.

    The grid's orientation classes are loaded first (once per process; several seconds for
    4608 orientations on a loaded machine), outside the query's time: otherwise the first
    query of each worker process would spend its time budget loading them and could end
    UNCERTAIN where every later one is proved.
    """
    prepare_grid(grid, obj)
    result = check_cage(hand.geometry(dict(joints or {})), obj, position, orientation, grid=grid,
                        mode=mode, memory_budget=memory_budget, time_budget=time_budget)
    return CheckResult.from_cage_result(result)


def prepare_grid(grid: GridSpec, obj) -> None:
    """
    Load (and cache) the orientation grid of ``grid`` reduced by the object's symmetry.

    Load (and cache in this process) the orientation grid of ``grid`` reduced by the
    object's symmetry; a grid the engine would refuse is left to it to refuse.
    """
    from .engine import orientations

    try:
        orientations.reduce(orientations.grid(grid.orientations), obj.symmetry)
    except (ValueError, KeyError):
        pass


class CageChecker:
    """
    A hand, an object, a grid and a mode, loaded once, to check many queries.

    Parameters
    ----------
    hand : ``"paper"``, a URDF file path, or a :class:`cage_ros.model.hand.Hand`.
    object : a :class:`cage_ros.engine.objects.ObjectShape`, or the scene file's ``object`` mapping
        (``{"type": "box", "dimensions": [0.02, 0.02, 0.02]}``, ``{"type": "mesh", "file": …}``).
    grid : a :class:`cage_ros.engine.result.GridSpec`, or the scene file's ``grid`` mapping
        (``{"voxel_size": 0.001, "orientations": 4608}``); default ``GridSpec()``.
    mode : ``"certified"`` (default) or ``"nominal"``.
    time_budget : seconds one certified answer may take (refinement stops there).
    memory_budget : bytes one query may need; larger grids are refused.
    workers : processes :meth:`check_many` uses (default: the engine's worker pool size,
        ``CAGE_ROS_WORKERS``); 1 checks in this process.

    Raises :class:`cage_ros.engine.result.QueryError` (a ``ValueError``) for a bad hand, object,
    grid or mode.

    """

    def __init__(self, hand: HandLike = 'paper', object: Any = None,  # noqa: A002 - issue's name
                 *,
                 grid: GridSpec | Mapping | None = None, mode: str = DEFAULT_MODE,
                 time_budget: float = DEFAULT_TIME_BUDGET,
                 memory_budget: int = DEFAULT_MEMORY_BUDGET, workers: int | None = None):
        if object is None:
            raise QueryError("CageChecker needs an object, e.g. {'type': 'box', 'dimensions': "
                             '[0.02, 0.02, 0.02]}')
        if mode not in MODES:
            raise QueryError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        if not (isinstance(time_budget,
                           (int, float)) and math.isfinite(time_budget) and time_budget > 0):
            raise QueryError('time_budget must be a finite number of seconds > 0, got '
                             f'{time_budget!r}')
        self.hand = _load_hand(hand)
        self.object = _load_object(object)
        self.grid = _grid_spec(grid)
        self.mode = mode
        self.time_budget = float(time_budget)
        self.memory_budget = int(memory_budget)
        self.workers = workers
        self._token = uuid.uuid4().hex  # names this checker in the worker processes' caches

    def __repr__(self) -> str:
        return (f'CageChecker(hand={self.hand.name!r}, object={self.object.source!r}, '
                f'grid={self.grid}, '
                f'mode={self.mode!r}, time_budget={self.time_budget})')

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.hand.joint_names

    def check(self, joints: Mapping[str, float] | None = None,
              pose: PoseLike = (0.0, 0.0, 0.0)) -> CheckResult:
        """
        Answer one query.

        Joint positions by name (rad / m; the others keep the hand's defaults) and the object's
        start pose (see :data:`PoseLike`).

        Raises :class:`QueryError` / ``ValueError`` for a query that cannot be answered
        (unknown joint, non-unit quaternion, a position outside the box, …).
        """
        from .model.hand import HandError

        position, orientation = as_pose(pose)
        try:
            return answer(self.hand, joints, self.object, position, orientation, self.grid,
                          self.mode,
                          self.time_budget, self.memory_budget)
        except HandError as exc:
            raise QueryError(str(exc)) from None

    def _check_query(self, q: Query | tuple) -> CheckResult:
        if isinstance(q, Query):
            return self.check(q.joints, (q.position, q.orientation))
        joints, pose = q
        return self.check(joints, pose)

    def check_many(self, queries: Iterable[Query | tuple], *, errors: str = 'report',
                   chunk_size: int = 4) -> Iterator[CheckResult]:
        """
        Answer many queries, in order, on the engine's worker processes.

        ``queries``: :class:`Query` objects or ``(joints, pose)`` pairs; read lazily (a
        generator is fine), at most a few chunks ahead of the answers.  ``errors``:
        ``"report"`` (a query that cannot be answered gives ``CheckResult.failed`` with the
        reason in ``detail``, the others go on) or ``"raise"``.  With one worker (or
        ``CAGE_ROS_WORKERS=1``) the queries are checked in this process.
        """
        if errors not in ('report', 'raise'):
            raise ValueError(f"errors must be 'report' or 'raise', got {errors!r}")
        from .engine import parallel

        workers = parallel.worker_count() if self.workers is None else max(1, int(self.workers))
        if workers <= 1:
            for q in queries:
                yield self._checked(q, errors)
            return
        chunks = chunked(queries, max(1, int(chunk_size)))
        for results in map_in_pool(_check_chunk, self._spec(), chunks, workers):
            for r in results:
                if errors == 'raise' and r.error:
                    raise QueryError(r.detail)
                yield r

    def _checked(self, q, errors: str) -> CheckResult:
        try:
            return self._check_query(q)
        except QUERY_ERRORS as exc:
            if errors == 'raise':
                raise
            return CheckResult.failed(' '.join(str(exc).split()), self.grid, self.mode)

    def _spec(self) -> tuple:
        return (self._token, self.hand, self.object, self.grid, self.mode, self.time_budget,
                self.memory_budget)


def chunked(items: Iterable, size: int) -> Iterator[list]:
    """Yield lists of ``size`` consecutive items (the last may be shorter), read lazily."""
    chunk: list = []
    for item in items:
        chunk.append(item)
        if len(chunk) >= size:
            yield chunk
            chunk = []
    if chunk:
        yield chunk


# ----------------------------------------------------------------- worker processes

#: in a worker process: the checkers built so far, by token (a few, most recent last)
_WORKER_CHECKERS: dict[str, CageChecker] = {}


def worker_setup() -> None:
    """
    Prepare this process to check whole queries.

    The engine runs here in one process (the worker is one of many already) and Ctrl-C is left to
    the driver.
    """
    import signal
    import threading

    os.environ['CAGE_ROS_WORKERS'] = '1'
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def _check_chunk(spec: tuple, queries: list) -> list[CheckResult]:
    worker_setup()
    token, hand, obj, grid, mode, time_budget, memory_budget = spec
    checker = _WORKER_CHECKERS.pop(token, None)
    if checker is None:
        checker = CageChecker.__new__(CageChecker)
        checker.hand, checker.object, checker.grid, checker.mode = hand, obj, grid, mode
        checker.time_budget, checker.memory_budget, checker.workers = time_budget, memory_budget, 1
        checker._token = token
    _WORKER_CHECKERS[token] = checker
    while len(_WORKER_CHECKERS) > 4:
        _WORKER_CHECKERS.pop(next(iter(_WORKER_CHECKERS)))
    return [checker._checked(q, 'report') for q in queries]


def map_in_pool(fn, spec, chunks: Iterable[list], workers: int, window: int | None = None,
                on_lost=None) -> Iterator[list]:
    """
    ``fn(spec, chunk)`` for each chunk on the engine's worker pool, results in order.

    At most ``window`` chunks (default ``4 * workers``) are in flight, so ``chunks`` is read
    lazily.  A worker that dies (the pool breaks) costs a restart of the pool and a resubmit
    of the chunks not yet answered; a chunk lost twice is answered by ``on_lost(chunk,
    reason)`` (default: raise).
    """
    from concurrent.futures.process import BrokenProcessPool

    from .engine import parallel

    window = 4 * workers if window is None else max(1, window)
    pending: deque = deque()  # [chunk, future, attempts]
    it = iter(chunks)
    try:
        while True:
            for chunk in islice(it, max(0, window - len(pending))):
                pending.append([chunk, parallel.get_pool(workers).submit(fn, spec, chunk), 1])
            if not pending:
                return
            entry = pending[0]
            if entry[1] is None:  # lost twice
                pending.popleft()
                if on_lost is None:
                    raise BrokenProcessPool('a worker process died twice while checking a chunk')
                yield on_lost(entry[0], 'a worker process died twice while checking this chunk')
                continue
            try:
                result = entry[1].result()
            except BrokenProcessPool:
                parallel.shutdown()
                pool = parallel.get_pool(workers)
                for e in pending:
                    if e[1].done() and not e[1].cancelled() and e[1].exception() is None:
                        continue
                    e[2] += 1
                    if e[2] > 2:
                        e[1] = None
                    else:
                        e[1] = pool.submit(fn, spec, e[0])
                continue
            pending.popleft()
            yield result
    finally:
        for e in pending:
            if e[1] is not None:
                e[1].cancel()


__all__ = ['CageChecker', 'CheckResult', 'Query', 'as_pose', 'answer', 'HandLike', 'PoseLike']
